# One replica on SQLite:    docker compose -f docker/compose.yaml up
# Two replicas, PostgreSQL and a reverse proxy on :8080:
#                           docker compose -f docker/compose.yaml --profile fleet up proxy
# VDA 5050 master control, a Mosquitto with passwords and per-vehicle ACLs, and one simulated
# vehicle (docs/vda5050-live.md):
#                           docker compose -f docker/compose.yaml --profile vda5050 up
# API keys come from a mounted file of hashes; create it with
#   .venv/bin/mecaplan keys add NAME --file docker/secrets/api-keys
# The broker's passwords (hashed) and master control's and the vehicle's own:
#   mosquitto_passwd -c -b docker/secrets/mosquitto-passwords mecaplan "$MASTER_PASSWORD"
#   mosquitto_passwd -b docker/secrets/mosquitto-passwords acme-1 "$VEHICLE_PASSWORD"
#   printf %s "$MASTER_PASSWORD" > docker/secrets/mqtt-master-password
#   printf %s "$VEHICLE_PASSWORD" > docker/secrets/mqtt-acme-1-password
x-mecaplan: &mecaplan
  build:
    context: ..
    dockerfile: docker/Dockerfile
  secrets:
    - api-keys
  restart: unless-stopped
  # SIGTERM drains in-flight plans within --grace-period (30 s); leave it that long.
  stop_grace_period: 40s

services:
  mecaplan:
    <<: *mecaplan
    ports:
      - "127.0.0.1:8000:8000"
    volumes:
      - mecaplan-data:/data

  postgres:
    image: postgres:16
    profiles: [fleet]
    environment:
      POSTGRES_USER: mecaplan
      POSTGRES_DB: mecaplan
      POSTGRES_HOST_AUTH_METHOD: trust  # reachable only on the compose network
    volumes:
      - postgres-data:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "mecaplan"]
      interval: 5s
    restart: unless-stopped

  replica:
    <<: *mecaplan
    profiles: [fleet]
    deploy:
      replicas: 2  # more replicas: --scale replica=N, all on the one database
    command: ["mecaplan", "serve", "--host", "0.0.0.0", "--port", "8000", "--workers", "2",
              "--api-keys", "/run/secrets/api-keys",
              "--database-url", "postgresql+psycopg://mecaplan@postgres/mecaplan"]
    depends_on:
      postgres:
        condition: service_healthy

  proxy:
    image: nginx:1.27-alpine
    profiles: [fleet]
    ports:
      - "127.0.0.1:8080:8000"
    volumes:
      - ./nginx.conf:/etc/nginx/conf.d/default.conf:ro
    depends_on: [replica]
    restart: unless-stopped

  mosquitto:
    image: eclipse-mosquitto:2
    profiles: [vda5050]
    ports:
      - "127.0.0.1:1883:1883"
    volumes:
      - ./mosquitto/mosquitto.conf:/mosquitto/config/mosquitto.conf:ro
      - ./mosquitto/acl:/mosquitto/config/acl:ro
      - ./secrets/mosquitto-passwords:/mosquitto/config/passwords:ro
      - mosquitto-data:/mosquitto/data
    restart: unless-stopped

  master:
    <<: *mecaplan
    profiles: [vda5050]
    ports:
      - "127.0.0.1:8001:8000"
    secrets: [api-keys, mqtt-master-password]
    volumes:
      - master-data:/data
      - ./secrets/vehicles:/run/vehicles:ro
    command: ["mecaplan", "serve", "--host", "0.0.0.0", "--port", "8000",
              "--api-keys", "/run/secrets/api-keys", "--data-dir", "/data",
              "--mqtt", "mqtt://mecaplan@mosquitto:1883",
              "--mqtt-password-file", "/run/secrets/mqtt-master-password",
              "--vehicles", "/run/vehicles"]
    depends_on: [mosquitto]

  vehicle:
    <<: *mecaplan
    profiles: [vda5050]
    secrets: [mqtt-acme-1-password]
    command: ["mecaplan", "vehicle", "--mqtt", "mqtt://acme-1@mosquitto:1883",
              "--mqtt-password-file", "/run/secrets/mqtt-acme-1-password",
              "--manufacturer", "acme", "--serial-number", "1", "--map", "site",
              "--map-version", "1"]
    depends_on: [mosquitto]

secrets:
  api-keys:
    file: ./secrets/api-keys
  mqtt-master-password:
    file: ./secrets/mqtt-master-password
  mqtt-acme-1-password:
    file: ./secrets/mqtt-acme-1-password

volumes:
  mecaplan-data:
  postgres-data:
  mosquitto-data:
  master-data:
