"""`python -m services.gateway`: the gateway's HTTP API (FUNCANON_PORT, default 8005)."""

import sys

import uvicorn

from services.gateway.app import create_app
from services.gateway.settings import GatewaySettings

if __name__ == "__main__":
    s = GatewaySettings()
    sys.setswitchinterval(s.gil_switch_ms / 1000)  # the control loop's thread waits for the GIL at every cycle
    uvicorn.run(create_app(s), host=s.host, port=s.port, log_config=None)
