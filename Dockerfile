# featdet detection service (with the cluster extra: also a Dask scheduler or worker).
#   docker build -t featdet . && docker run -p 8000:8000 -v featdet-data:/data featdet
#   docker run --network host -v /shared/featdet:/shared/featdet featdet dask worker tcp://HOST:8786 --nthreads 1
# .ci/wheel_smoke.sh performs the same steps (wheel, fresh environment, install,
# `featdet serve`, health check) without a Docker engine.

# -- build: a wheel of the package ---------------------------------------------------------
FROM python:3.11-slim AS build
WORKDIR /src
COPY pyproject.toml README.md ./
COPY featdet ./featdet
COPY service ./service
RUN pip wheel --no-cache-dir --no-deps --wheel-dir /wheels .

# -- runtime: the wheel and its dependencies, run as a non-root user ------------------------
FROM python:3.11-slim
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    FEATDET_DATA_DIR=/data \
    FEATDET_PORT=8000
RUN useradd --create-home --uid 10001 --shell /usr/sbin/nologin featdet \
    && mkdir -p /data && chown featdet:featdet /data
COPY --from=build /wheels /wheels
# With the cluster extra (Dask distributed): the same image runs `featdet serve --executor
# dask`, `dask scheduler` and `dask worker` (README, "Running on a cluster"). Not the
# reconstruct extra: PyMeshLab is GPL, and the image stays under featdet's licence.
RUN pip install "$(echo /wheels/featdet-*.whl)[cluster]" && rm -rf /wheels
USER featdet
WORKDIR /home/featdet
# Compile the Numba kernels into the image, so no container start pays for it, on every core
# of the build its CPU quota and memory allow (warm_processes: the build step runs alone). The cache is
# specific to the build machine's CPU: on another CPU the first worker recompiles it (on
# every core, the other workers waiting for it: service.executor) into this directory.
ENV NUMBA_CACHE_DIR=/home/featdet/.numba-cache
RUN python -c "from featdet.kernels.warmup import warm_processes, warm_up; \
print(f'kernels compiled in {warm_up(processes=warm_processes()):.0f} s')"
VOLUME ["/data"]
EXPOSE 8000
# slim images have no curl: ask /health with the standard library.
HEALTHCHECK --interval=30s --timeout=5s --start-period=30s --retries=3 \
    CMD ["python", "-c", "import sys, urllib.request; sys.exit(urllib.request.urlopen('http://127.0.0.1:8000/health', timeout=4).status != 200)"]
CMD ["featdet", "serve", "--host", "0.0.0.0"]
