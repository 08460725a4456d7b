"""Service settings: every limit and switch of the REST service, read from the environment.

Each field can be set as ``SEMIDAE_<FIELD>`` (for example ``SEMIDAE_DATA_DIR=/data``,
``SEMIDAE_API_TOKEN=...``, ``SEMIDAE_CORS_ORIGINS='["http://localhost:3000"]'``).
:func:`get_settings` is the cached accessor the routers depend on; tests build their own
:class:`Settings` and pass it to :func:`semidae.app.main.create_app`.
"""
from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    """Configuration of one service instance (see the module docstring for the env names)."""

    model_config = SettingsConfigDict(env_prefix="SEMIDAE_", extra="ignore")

    data_dir: Path = Field(Path("./semidae-data"), description="SQLite store, recordings and job outputs "
                                                               "(default ./semidae-data, relative to the working directory)")
    database_url: str | None = Field(
        None, description="postgresql://user:password@host/dbname selects the PostgreSQL store (several "
        "servers, several hosts); None keeps the embedded SQLite store in data_dir (one host)")
    server_id: str | None = Field(
        None, description="this server's name among several sharing a database; default host:data_dir")
    host: str = Field("127.0.0.1", description="bind address; loopback unless asked otherwise")
    port: int = Field(8000, ge=0, le=65535)
    dask_scheduler: str | None = Field(
        None, description="tcp://host:8786 selects the Dask executor; None runs jobs in local processes"
    )
    api_token: str | None = Field(
        None, description="when set, every mutating request needs 'Authorization: Bearer <token>'"
    )
    cors_origins: list[str] = Field(default_factory=list, description="CORS is off when empty")
    allowed_hosts: list[str] | None = Field(
        None, description="Host header values accepted; None = loopback names when bound to loopback, else any"
    )
    max_upload_bytes: int = Field(20 * 1024 * 1024, gt=0, description="largest accepted upload or JSON body")
    max_model_bytes: int = Field(1_000_000, gt=0, le=2_000_000, description="largest accepted model file")
    max_steps_per_job: int = Field(20_000, gt=0, description="largest integration step count of one job")
    max_trajectories_per_job: int = Field(64, gt=0, description="most recordings/trajectories one job may use")
    max_queued_jobs: int = Field(100, gt=0, description="submissions beyond this many queued jobs get 429")
    max_concurrent_jobs: int = Field(2, gt=0, description="jobs running at the same time")
    job_wall_time_s: float = Field(3600.0, gt=0, description="a job running longer is stopped and marked failed")
    extra_kinds: dict[str, str] = Field(
        default_factory=dict,
        description="extra job kinds as {kind: 'module:function'} (diagnostics and tests)",
    )

    @field_validator("api_token")
    @classmethod
    def _empty_token_is_none(cls, v: str | None) -> str | None:
        return v or None

    def effective_allowed_hosts(self) -> list[str]:
        """The Host allowlist in force (DNS-rebinding protection for a loopback-bound server)."""
        if self.allowed_hosts is not None:
            return self.allowed_hosts
        if self.host in ("127.0.0.1", "localhost", "::1"):
            return ["127.0.0.1", "localhost", "::1", "[::1]"]
        return ["*"]

    @field_validator("database_url")
    @classmethod
    def _postgres_url(cls, v: str | None) -> str | None:
        if not v:
            return None
        if not v.startswith(("postgresql://", "postgres://")):
            raise ValueError("must be a postgresql://user:password@host:port/dbname URL")
        return v

    @property
    def db_path(self) -> Path:
        """The SQLite file inside the data directory."""
        return Path(self.data_dir) / "semidae.sqlite3"


@lru_cache
def get_settings() -> Settings:
    """The process-wide settings, read once from the environment."""
    return Settings()
