"""The scrapelab service: FastAPI on uvicorn, a job store, a process supervisor (``scrapelab serve``)."""

__version__ = "0.1.0"
