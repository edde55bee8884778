# timesight services image: one image, `timesight <service>` picks the service.
# Build from the repository root: docker build -f deploy/Dockerfile -t timesight .
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
RUN useradd --create-home --uid 10001 --shell /usr/sbin/nologin timesight
WORKDIR /app

# Dependencies in their own layer: they change far less often than the code.
COPY pyproject.toml constraints.txt ./
# The runtime dependencies and the `ros` extra (rosbags, for `timesight ros-bridge`), not the dev/train ones.
RUN python -c "import tomllib; p = tomllib.load(open('pyproject.toml','rb'))['project']; \
print('\n'.join(p['dependencies'] + p['optional-dependencies']['ros']))" \
        > requirements.txt \
    && pip install -c constraints.txt -r requirements.txt

# The code and the shipped model (services/perception/models/) go in last.
COPY README.md ./
COPY shared ./shared
COPY services ./services
RUN pip install --no-deps . && mkdir -p /data && chown timesight /data

USER timesight
VOLUME ["/data"]
ENTRYPOINT ["timesight"]
CMD ["--help"]
