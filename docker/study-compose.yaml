# A Dask cluster for `mecaplan study` (issue 14), separate from the service (compose.yaml).
# From the repository root:
#   docker compose -f docker/study-compose.yaml up -d --build --scale worker=4
#   docker compose -f docker/study-compose.yaml run --rm study \
#       mecaplan study --suite random:100 --out /out/random100 --scheduler tcp://scheduler:8786
#   docker compose -f docker/study-compose.yaml down
# The report lands in ./study-out on the host. The client runs in the compose network too, as
# Dask clients fetch results from the workers directly.
x-project: &project
  image: mecaplan-study
  build:
    context: ..
    dockerfile: docker/Dockerfile
  environment: &environment
    # One retry of a case whose worker died, then the case is recorded as failed.
    DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES: "1"
    # One thread per worker for the numerical libraries, as service/planning/pool.py.
    OMP_NUM_THREADS: "1"
    OPENBLAS_NUM_THREADS: "1"
    MKL_NUM_THREADS: "1"
  healthcheck:
    disable: true  # the image's check asks the service's /healthz, which these do not run

services:
  scheduler:
    <<: *project
    command: ["dask", "scheduler", "--port", "8786", "--no-dashboard"]
    ports:
      - "127.0.0.1:8786:8786"
  worker:
    <<: *project
    # One process and one thread per container: scale the containers to the cores.
    command: ["dask", "worker", "tcp://scheduler:8786", "--nworkers", "1", "--nthreads", "1",
              "--no-dashboard"]
    depends_on: [scheduler]
  study:
    <<: *project
    profiles: [client]
    volumes:
      - ../study-out:/out
    depends_on: [scheduler, worker]
