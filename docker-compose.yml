# FunCanon deployment. Build the shared base image first: `make images` (docker build -f docker/base.Dockerfile).
# Every service asks for a key (FUNCANON_CLIENT_KEY, FUNCANON_OPERATOR_KEY; `funcanon stack up` makes both into
# .funcanon/keys.env, with Redis's password) and refuses all but its probes without one. Only the gateway and the
# aligner are published; the rest is reached on the stack's own network.
name: funcanon

x-service: &service
  restart: unless-stopped
  environment: &env
    FUNCANON_REDIS_URL: redis://:${FUNCANON_REDIS_PASSWORD:-}@redis:6379/0
    FUNCANON_CLIENT_KEY: ${FUNCANON_CLIENT_KEY:-}
    FUNCANON_OPERATOR_KEY: ${FUNCANON_OPERATOR_KEY:-}
    FUNCANON_AUTH: ${FUNCANON_AUTH:-on}  # off: no keys asked (a developer's machine; every service warns)
    FUNCANON_LOG_LEVEL: ${FUNCANON_LOG_LEVEL:-INFO}

services:
  redis:
    image: redis:7.0-alpine
    # a password; the append-only file kept; under its memory cap only keys with a TTL (cached frames, previews)
    # are evicted, never the meshes (stored without one: tasks and workers fetch them by key)
    command: ["redis-server", "--requirepass", "${FUNCANON_REDIS_PASSWORD:-}", "--appendonly", "yes",
              "--maxmemory", "${FUNCANON_REDIS_MAXMEMORY:-2gb}", "--maxmemory-policy", "volatile-lru"]
    environment:
      FUNCANON_REDIS_PASSWORD: ${FUNCANON_REDIS_PASSWORD:-}
    expose: ["6379"]
    volumes: ["redis-data:/data"]
    healthcheck:
      test: ["CMD-SHELL", "REDISCLI_AUTH=\"$$FUNCANON_REDIS_PASSWORD\" redis-cli ping | grep -q PONG"]
      interval: 5s
      timeout: 2s
      retries: 10

  decomposer:
    <<: *service
    build:
      context: .
      dockerfile: services/decomposer/Dockerfile
      args: { BASE_IMAGE: "funcanon-base:latest" }
    image: funcanon-decomposer:latest
    command: ["uvicorn", "services.decomposer.app:app", "--host", "0.0.0.0", "--port", "8001", "--no-access-log"]
    environment:
      <<: *env
      FUNCANON_PORT: "8001"
      FUNCANON_LLM_BASE_URL: ${FUNCANON_LLM_BASE_URL:-}
      FUNCANON_LLM_MODEL: ${FUNCANON_LLM_MODEL:-gpt-4o}
      FUNCANON_LLM_API_KEY: ${FUNCANON_LLM_API_KEY:-}
    expose: ["8001"]
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8001/healthz', timeout=2)"]
      interval: 10s
      timeout: 3s
      retries: 5

  aligner:
    <<: *service
    build:
      context: .
      dockerfile: services/aligner/Dockerfile
      args: { BASE_IMAGE: "funcanon-base:latest" }
    image: funcanon-aligner:latest
    command: ["uvicorn", "services.aligner.app:app", "--host", "0.0.0.0", "--port", "8002", "--no-access-log"]
    environment:
      <<: *env
      FUNCANON_PORT: "8002"
      FUNCANON_MAX_UPLOAD_MB: ${FUNCANON_MAX_UPLOAD_MB:-50}
      FUNCANON_VLM_BASE_URL: ${FUNCANON_VLM_BASE_URL:-}
      FUNCANON_VLM_MODEL: ${FUNCANON_VLM_MODEL:-gpt-4o}
      FUNCANON_VLM_API_KEY: ${FUNCANON_VLM_API_KEY:-}
      FUNCANON_DINOV2_PATH: ${FUNCANON_DINOV2_PATH:-}
    ports: ["8002:8002"]
    depends_on:
      redis: { condition: service_healthy }
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8002/healthz', timeout=2)"]
      interval: 10s
      timeout: 3s
      retries: 5

  policy:
    <<: *service
    build:
      context: .
      dockerfile: services/policy/Dockerfile
      args: { BASE_IMAGE: "funcanon-base:latest" }
    image: funcanon-policy:latest
    command: ["python", "-m", "services.policy"]
    environment:
      <<: *env
      FUNCANON_PORT: "8003"
      FUNCANON_GRPC_PORT: "50051"
      FUNCANON_QUEUE: redis
      FUNCANON_CKPT: ${FUNCANON_CKPT:-funcanon/policy/default/model.pt}  # the workers' own: see their comment
    expose: ["8003", "50051"]
    depends_on:
      redis: { condition: service_healthy }
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8003/healthz', timeout=2)"]
      interval: 10s
      timeout: 3s
      retries: 5

  # batch workers on the Redis Stream: `docker compose up --scale policy-worker=N`
  policy-worker:
    <<: *service
    build:
      context: .
      dockerfile: services/policy/Dockerfile
      args: { BASE_IMAGE: "funcanon-base:latest" }
    image: funcanon-policy:latest
    command: ["python", "-m", "services.policy.worker"]
    environment:
      <<: *env
      # the default checkpoint (funcanon/policy/default/README.md), which also pours the stack's kettle -> cup;
      # FUNCANON_CKPT names another (the same for the front-end)
      FUNCANON_CKPT: ${FUNCANON_CKPT:-funcanon/policy/default/model.pt}
      FUNCANON_MAX_BATCH: ${FUNCANON_MAX_BATCH:-64}
      FUNCANON_MAX_WAIT_MS: ${FUNCANON_MAX_WAIT_MS:-2}
      FUNCANON_TORCH_THREADS: ${FUNCANON_TORCH_THREADS:-1}
      FUNCANON_HEARTBEAT_FILE: /tmp/funcanon-policy-worker.alive
    depends_on:
      redis: { condition: service_healthy }
    healthcheck:
      test: ["CMD", "python", "-c", "import os, sys, time; sys.exit(time.time() - os.path.getmtime('/tmp/funcanon-policy-worker.alive') > 10)"]
      interval: 10s
      timeout: 3s
      retries: 5
      start_period: 60s

  sim:
    <<: *service
    build:
      context: .
      dockerfile: services/sim/Dockerfile
      args: { BASE_IMAGE: "funcanon-base:latest" }
    image: funcanon-sim:latest
    command: ["python", "-m", "services.sim"]
    environment:
      <<: *env
      FUNCANON_HOST: 0.0.0.0
      FUNCANON_PORT: "8004"
      FUNCANON_GRPC_PORT: "50052"
      FUNCANON_MAX_SESSIONS: ${FUNCANON_SIM_MAX_SESSIONS:-8}
      FUNCANON_IDLE_TIMEOUT_S: ${FUNCANON_SIM_IDLE_TIMEOUT_S:-300}
    expose: ["8004", "50052"]
    depends_on:
      redis: { condition: service_healthy }
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8004/healthz', timeout=2)"]
      interval: 10s
      timeout: 3s
      retries: 5

  gateway:
    <<: *service
    build:
      context: .
      dockerfile: services/gateway/Dockerfile
      args: { BASE_IMAGE: "funcanon-base:latest" }
    image: funcanon-gateway:latest
    command: ["python", "-m", "services.gateway"]
    environment:
      <<: *env
      FUNCANON_PORT: "8005"
      FUNCANON_DECOMPOSER_URL: http://decomposer:8001
      FUNCANON_ALIGNER_URL: http://aligner:8002
      FUNCANON_POLICY_TARGET: policy:50051
      FUNCANON_SIM_TARGET: sim:50052
      FUNCANON_RATE_HZ: ${FUNCANON_RATE_HZ:-100}
      FUNCANON_WATCHDOG_MS: ${FUNCANON_WATCHDOG_MS:-200}
      FUNCANON_TASKS_PER_MINUTE: ${FUNCANON_TASKS_PER_MINUTE:-30}  # POST /tasks per key (429 beyond)
      FUNCANON_FRANKA_HOST: ${FUNCANON_FRANKA_HOST:-172.16.0.2}  # the robot's control box ("driver": "franka")
      FUNCANON_FRANKA_REALTIME_IGNORE: ${FUNCANON_FRANKA_REALTIME_IGNORE:-false}  # true only for franky-sim
      FUNCANON_FRANKA_DYNAMICS_FACTOR: ${FUNCANON_FRANKA_DYNAMICS_FACTOR:-0.1}  # of the Panda's limits
      FUNCANON_FRANKA_CAMERA: ${FUNCANON_FRANKA_CAMERA:-none}  # realsense: track the objects with a depth camera
      FUNCANON_FRANKA_CAMERA_POSE: ${FUNCANON_FRANKA_CAMERA_POSE:-}  # JSON: the camera's pose in the base frame
      FUNCANON_LOOP_PRIORITY: ${FUNCANON_LOOP_PRIORITY:-10}  # the control loop at SCHED_FIFO; 0: normal
    cap_add: [SYS_NICE]  # what SCHED_FIFO needs (without it the loop runs normally scheduled, and says so)
    ports: ["8005:8005"]
    depends_on:
      decomposer: { condition: service_healthy }
      aligner: { condition: service_healthy }
      policy: { condition: service_healthy }
      policy-worker: { condition: service_healthy }
      sim: { condition: service_healthy }
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8005/healthz', timeout=2)"]
      interval: 10s
      timeout: 3s
      retries: 5

volumes:
  redis-data:
