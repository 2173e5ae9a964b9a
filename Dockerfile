# seapose for the Raspberry Pi 4 (64-bit OS). No compiler, no apt packages: every runtime
# dependency of pyproject.toml has an aarch64 wheel for Python 3.11.
#   docker build --platform linux/arm64 -t seapose .
#   docker run ... (see README, "On the Raspberry Pi")
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    SEAPOSE_CONFIG_DIR=/config \
    SEAPOSE_RECORDING_DIR=/data/recordings \
    SEAPOSE_IMU_RESET_PIN=none

# Non-root user in dialout (UART) and video (camera); Debian and Pi OS give these groups the same
# ids (20, 44), so the devices passed in with --device keep working.
RUN useradd --system --uid 10001 --user-group --groups dialout,video --home-dir /config --no-create-home \
        seapose \
    && mkdir -p /config /data/recordings \
    && chown -R seapose:seapose /config /data

# Editable install: the dashboard in static/ sits next to the packages, outside what a wheel
# would carry, and the app serves it from the source tree. No extras: runtime dependencies only.
WORKDIR /opt/seapose
COPY pyproject.toml README.md ./
COPY app ./app
COPY drivers ./drivers
COPY fusion ./fusion
COPY calibration_store ./calibration_store
COPY core ./core
COPY static ./static
RUN pip install -e .

USER seapose
VOLUME ["/config", "/data"]
EXPOSE 8080 8081
HEALTHCHECK --interval=30s --timeout=5s --start-period=60s --retries=3 \
    CMD ["python", "-c", "import sys, urllib.request; sys.exit(urllib.request.urlopen('http://127.0.0.1:8080/api/v1/status', timeout=4).status != 200)"]
ENTRYPOINT ["seapose"]
CMD ["serve", "--source", "live", "--host", "0.0.0.0", "--port", "8080"]
