# One image for every forksight service (router, gateway, per-AGV services).
FROM python:3.11-slim
ENV PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1
WORKDIR /app
COPY pyproject.toml README.md ./
COPY forksight ./forksight
COPY services ./services
COPY calibration ./calibration
COPY dashboard ./dashboard
COPY deploy ./deploy
RUN pip install --no-cache-dir . && useradd --create-home forksight && mkdir -p /var/lib/forksight \
    && chown forksight /var/lib/forksight
USER forksight
ENTRYPOINT ["forksight"]
CMD ["--help"]
