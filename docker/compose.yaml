# The server with its volumes: the database (a named volume), the data root (read-only) and the
# API key file. Make the key file first: scancov keys add --file docker/keys.txt --role admin --name ops
# PostgreSQL and separate workers join this file once the scale-out issue lands.
services:
  scancov:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: scancov:latest
    ports:
      - "50051:50051"
      - "8080:8080"
    environment:
      SCANCOV_API_KEYS: /etc/scancov/keys.txt
      RUST_LOG: info
      SCANCOV_LOG_FORMAT: json
    volumes:
      - scancov-db:/var/lib/scancov
      - ../data:/data:ro
      - ./keys.txt:/etc/scancov/keys.txt:ro
    restart: unless-stopped
    stop_grace_period: 60s

volumes:
  scancov-db: {}
