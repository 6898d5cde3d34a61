# scancov on one PostgreSQL queue: PostgreSQL, one API node (`scancov serve --workers 0`) and N
# labelling workers (`scancov worker`; `docker compose up --scale worker=3`). Make the API key file
# first: scancov keys add --file docker/keys.txt --role admin --name ops
#
# Job specs hold absolute paths as the API node resolved them, so every worker mounts the data root
# at the API node's path (/data; across machines: a shared filesystem at the same path). The model
# repository is the image's own (/opt/scancov/models) on every container.
# One host without PostgreSQL: the `scancov` service alone with SCANCOV_DB unset (the image's
# default, a SQLite file in the scancov-db volume) and its default one worker.
services:
  postgres:
    image: postgres:15
    environment:
      POSTGRES_USER: scancov
      POSTGRES_PASSWORD: scancov
      POSTGRES_DB: scancov
    volumes:
      - scancov-pg:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "scancov"]
      interval: 2s
      retries: 30
    restart: unless-stopped

  scancov:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: scancov:latest
    command: ["--workers", "0"]
    ports:
      - "50051:50051"
      - "8080:8080"
    environment:
      SCANCOV_DB: postgres://scancov:scancov@postgres:5432/scancov
      SCANCOV_API_KEYS: /etc/scancov/keys.txt
      RUST_LOG: info
      SCANCOV_LOG_FORMAT: json
    volumes:
      - ../data:/data:ro
      - ./keys.txt:/etc/scancov/keys.txt:ro
    depends_on:
      postgres:
        condition: service_healthy
    restart: unless-stopped
    stop_grace_period: 60s

  worker:
    image: scancov:latest
    entrypoint: ["/opt/scancov/bin/scancov", "worker"]
    command: ["--db", "postgres://scancov:scancov@postgres:5432/scancov", "--workers", "1"]
    environment:
      ORT_DYLIB_PATH: /opt/scancov/lib/libonnxruntime.so.1.31.1
      RUST_LOG: info
    volumes:
      - ../data:/data:ro
    depends_on:
      postgres:
        condition: service_healthy
      scancov:
        condition: service_started
    restart: unless-stopped
    # SIGTERM hands the running frame back to the queue; a frame takes seconds.
    stop_grace_period: 60s

volumes:
  scancov-pg: {}
