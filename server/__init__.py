"""The scrapelab service (FastAPI); arrives with the supervision-service issue."""
