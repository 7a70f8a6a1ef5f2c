"""`python -m services.sim`: the gRPC server (FUNCANON_GRPC_PORT, default 50052) and the HTTP mirror
(FUNCANON_PORT, default 8004) on one session pool; idle sessions are reclaimed in the background."""

import uvicorn

from funcanon.sim.session import SessionPool
from services.common.auth import Keys
from services.common.cache import ByteStore
from services.common.meshes import MeshStore
from services.sim.app import create_app, publish_meshes
from services.sim.grpc_server import serve
from services.sim.settings import SimSettings

if __name__ == "__main__":
    s = SimSettings()
    meshes = MeshStore(ByteStore(s.redis_url))
    pool = SessionPool(s.max_sessions, s.idle_timeout_s, on_create=lambda session: publish_meshes(session, meshes))
    reaper = pool.start_reaper()
    server, _ = serve(pool, s.host, s.grpc_port, s.grpc_workers, Keys.of(s))
    try:
        uvicorn.run(create_app(s, pool), host=s.host, port=s.port, log_config=None)
    finally:
        reaper.set()
        server.stop(grace=5).wait()
        pool.close_all()
