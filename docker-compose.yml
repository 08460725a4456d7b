# The API, a Dask scheduler and two Dask workers sharing one data volume.
# The workers open the store at the same path (/data) as the API: that is the contract.
#   docker compose up --build        then open http://localhost:8000
services:
  api:
    build: .
    image: semidae:latest
    ports:
      - "127.0.0.1:8000:8000"
    environment:
      SEMIDAE_DASK_SCHEDULER: tcp://scheduler:8786
      # SEMIDAE_API_TOKEN: change-me        # require a bearer token on every mutating request
    volumes:
      - semidae-data:/data
      - semidae-cache:/home/semidae/.cache/semidae   # generated kernels and compiled F-layers
    depends_on:
      - scheduler
    restart: unless-stopped

  scheduler:
    image: semidae:latest
    command: ["dask", "scheduler", "--port", "8786", "--dashboard-address", ":8787"]
    restart: unless-stopped

  worker-1: &worker
    image: semidae:latest
    command: ["dask", "worker", "tcp://scheduler:8786", "--nthreads", "1", "--nworkers", "1",
              "--name", "worker-1", "--no-dashboard"]
    volumes:
      - semidae-data:/data
      - semidae-cache:/home/semidae/.cache/semidae
    depends_on:
      - scheduler
    restart: unless-stopped

  worker-2:
    <<: *worker
    command: ["dask", "worker", "tcp://scheduler:8786", "--nthreads", "1", "--nworkers", "1",
              "--name", "worker-2", "--no-dashboard"]

volumes:
  semidae-data:
  semidae-cache:
