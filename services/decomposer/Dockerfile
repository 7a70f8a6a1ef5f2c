ARG BASE_IMAGE=funcanon-base:latest
FROM ${BASE_IMAGE}
ENV FUNCANON_PORT=8001
EXPOSE 8001
CMD ["uvicorn", "services.decomposer.app:app", "--host", "0.0.0.0", "--port", "8001", "--no-access-log"]
