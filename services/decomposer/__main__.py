"""`python -m services.decomposer`: serve on FUNCANON_HOST:FUNCANON_PORT (default 127.0.0.1:8001)."""

import uvicorn

from services.decomposer.settings import DecomposerSettings

if __name__ == "__main__":
    s = DecomposerSettings()
    uvicorn.run("services.decomposer.app:app", host=s.host, port=s.port, log_config=None)
