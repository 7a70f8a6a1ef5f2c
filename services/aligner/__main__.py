"""`python -m services.aligner`: serve on FUNCANON_HOST:FUNCANON_PORT (default 127.0.0.1:8002)."""

import uvicorn

from services.aligner.settings import AlignerSettings

if __name__ == "__main__":
    s = AlignerSettings()
    uvicorn.run("services.aligner.app:app", host=s.host, port=s.port, log_config=None)
