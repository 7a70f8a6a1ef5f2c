# FunCanon: `make demo` runs the main job, `make test` the whole test suite; both set everything up first.
VENV := .venv
BIN := $(VENV)/bin
export REDIS_URL ?= redis://127.0.0.1:6379/0

.PHONY: setup demo test lint bench clean images protos

$(VENV)/.installed: pyproject.toml constraints.txt scripts/setup.sh
	bash scripts/setup.sh

setup: $(VENV)/.installed

demo: setup
	$(BIN)/funcanon demo

lint: setup
	$(BIN)/ruff check funcanon services tests bench
	$(BIN)/mypy

test: setup
	bash scripts/ensure-redis.sh
	$(BIN)/ruff check funcanon services tests bench
	$(BIN)/mypy
	$(BIN)/pytest -q

# every benchmark once; each writes under out/bench/ (give a script --record to replace the committed figures)
bench: setup
	bash scripts/ensure-redis.sh
	$(BIN)/python -m bench.decompose
	$(BIN)/python -m bench.align_service
	$(BIN)/python -m bench.align
	$(BIN)/python -m bench.sim
	$(BIN)/python -m bench.tracking
	$(BIN)/funcanon bench serve
	$(BIN)/funcanon bench gateway

# gRPC code for services/ from protos/ (checked in; tests/services/test_protos.py checks it is current)
protos: setup
	$(BIN)/python -m grpc_tools.protoc -Iservices/gen=protos --python_out=. --grpc_python_out=. --pyi_out=. \
		$$(find protos -name '*.proto')

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache

images:
	docker build -f docker/base.Dockerfile -t funcanon-base:latest .
	docker compose build
