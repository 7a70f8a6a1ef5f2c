ARG BASE_IMAGE=funcanon-base:latest
FROM ${BASE_IMAGE}
ENV FUNCANON_HOST=0.0.0.0 FUNCANON_PORT=8003 FUNCANON_GRPC_PORT=50051
EXPOSE 8003 50051
# the front-end; the workers run the same image with `python -m services.policy.worker`
CMD ["python", "-m", "services.policy"]
