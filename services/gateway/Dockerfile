ARG BASE_IMAGE=funcanon-base:latest
FROM ${BASE_IMAGE}
ENV FUNCANON_HOST=0.0.0.0 FUNCANON_PORT=8005
EXPOSE 8005
CMD ["python", "-m", "services.gateway"]
