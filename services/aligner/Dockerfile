ARG BASE_IMAGE=funcanon-base:latest
FROM ${BASE_IMAGE}
ENV FUNCANON_PORT=8002
EXPOSE 8002
CMD ["uvicorn", "services.aligner.app:app", "--host", "0.0.0.0", "--port", "8002", "--no-access-log"]
