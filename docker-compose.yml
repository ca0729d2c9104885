# rigidity on PostgreSQL: one API process and three worker processes sharing one database.
#
#   docker compose up --build        # the API on http://localhost:8080
#
# NOTE: no Docker engine was available where this file was written; it has not been run.
# What it describes is what the tests run without Docker: `tests/drill.rs` starts one
# `--role api` and three `--role worker` processes of the same binary on one PostgreSQL
# database (a server of its own from `scripts/postgres.sh`), and `.ci/run` runs it.
services:
  db:
    image: postgres:15
    environment:
      POSTGRES_USER: rigidity
      POSTGRES_PASSWORD: rigidity
      POSTGRES_DB: rigidity
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "rigidity", "-d", "rigidity"]
      interval: 5s
      timeout: 5s
      retries: 10

  # Applies the schema once; the API and workers start after it (each would also apply it).
  migrate:
    build: .
    command: ["migrate"]
    environment:
      RIGIDITY_DATABASE: postgres://rigidity:rigidity@db:5432/rigidity
    depends_on:
      db:
        condition: service_healthy

  api:
    build: .
    command: ["serve", "--role", "api"]
    environment:
      RIGIDITY_DATABASE: postgres://rigidity:rigidity@db:5432/rigidity
      RIGIDITY_BIND: 0.0.0.0:8080
    ports:
      - "8080:8080"
    depends_on:
      migrate:
        condition: service_completed_successfully

  worker:
    build: .
    command: ["serve", "--role", "worker", "--workers", "1"]
    environment:
      RIGIDITY_DATABASE: postgres://rigidity:rigidity@db:5432/rigidity
      # Workers serve /healthz, /readyz and /metrics only.
      RIGIDITY_BIND: 0.0.0.0:8080
    deploy:
      replicas: 3
    depends_on:
      migrate:
        condition: service_completed_successfully

volumes:
  pgdata:
