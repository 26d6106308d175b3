# One image for every Ares service: compose.yaml runs each service as its own container from it,
# with `ares <command>` as the entry point. Slim Python 3.11, exactly the versions in
# constraints.txt, the repository (code, robot model, primitives), and the numba kernels and
# recognition tables built at build time, so a container starts in seconds instead of compiling
# for a minute. (numba keys its cache by CPU: on a host with another CPU model each service compiles
# once more at its first start, into the container's own layer.)
FROM python:3.11-slim-bookworm

ENV PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /app

# The dependencies first, pinned: this layer is rebuilt only when pyproject.toml or constraints.txt change.
COPY pyproject.toml constraints.txt ./
RUN python -c "import tomllib; print('\n'.join(tomllib.load(open('pyproject.toml', 'rb'))['project']['dependencies']))" \
        > /tmp/requirements.txt \
 && pip install -c constraints.txt -r /tmp/requirements.txt

COPY README.md ./
COPY shared ./shared
COPY services ./services
COPY models ./models
COPY benchmarks ./benchmarks
RUN pip install --no-deps -e . \
 && mkdir -p recordings \
 && ares warm

ENTRYPOINT ["ares"]
CMD ["--help"]
