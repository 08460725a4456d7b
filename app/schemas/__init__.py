"""Request and response bodies of the REST API (storage rows live in :mod:`semidae.app.store`)."""
