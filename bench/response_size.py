"""Answer sizes (v1, compact, gzip) and what typing and compressing them costs.

    .venv/bin/python -m bench.response_size

Starts `mecaplan serve` on a free loopback port (its own temporary data directory, a work
budget of 60 s so that `segments: 1000` is served) and asks for the README example and for
the same request with `"decomposition": {"segments": 1000}`, then fetches each stored plan
in the v1 and compact forms, with and without gzip, and prints the bytes on the wire. Then,
in this process, on the larger answer: encoding it (Starlette's JSONResponse, as the service
does), validating and dumping it through the pydantic model (what a FastAPI response_model
would add), the compact transform, and gzip at levels 1, 6 and 9. Each time is the median
of 5 runs.
"""

from __future__ import annotations

import gzip
import sys
import tempfile

import httpx
from fastapi import FastAPI
from fastapi.testclient import TestClient
from starlette.responses import JSONResponse

from bench.common import MECAPLAN, parser, serve, timed
from service.contract.answers import Plan
from service.contract.plan_request import PLAN_EXAMPLE
from service.planning.render import compact

REQUESTS = {"README example": PLAN_EXAMPLE,
            "segments 1000": PLAN_EXAMPLE | {"decomposition": {"segments": 1000}}}
FORMS = {"v1": "", "compact": "?format=compact",
         "compact+trajectory": "?format=compact&include=trajectory"}


def sizes(url: str) -> dict[str, dict]:
    plans = {}
    with httpx.Client(base_url=url, timeout=300) as client:
        for name, body in REQUESTS.items():
            reply = client.post("/v1/plans", json=body, headers={"Accept-Encoding": "identity"})
            assert reply.status_code == 200, reply.text
            plans[name] = reply.json()
            row = []
            for form, query in FORMS.items():
                path = f"/v1/plans/{plans[name]['id']}{query}"
                plain = client.get(path, headers={"Accept-Encoding": "identity"})
                packed = client.get(path, headers={"Accept-Encoding": "gzip"})
                assert packed.headers.get("content-encoding") == "gzip"
                row.append(f"{form} {len(plain.content) / 1000:.1f} kB "
                           f"(gzip {int(packed.headers['content-length']) / 1000:.1f} kB)")
            intervals = sum(len(c["wheel_schedule"]["intervals"])
                            for c in plans[name]["controllers"].values())
            print(f"{name} ({intervals} schedule intervals): " + ", ".join(row), flush=True)
    return plans


def costs(plan: dict) -> None:
    body = JSONResponse(plan).body
    typed = FastAPI()
    typed.get("/typed", response_model=Plan)(lambda: plan)
    typed.get("/plain")(lambda: JSONResponse(plan))
    client = TestClient(typed)
    runs = {
        "encode (JSONResponse)": lambda: JSONResponse(plan),
        "model validate + dump": lambda: Plan.model_validate(plan).model_dump(mode="json"),
        "FastAPI route with response_model": lambda: client.get("/typed"),
        "FastAPI route returning JSONResponse": lambda: client.get("/plain"),
        "compact transform": lambda: compact(plan),
    }
    for level in (1, 6, 9):
        runs[f"gzip level {level} ({len(gzip.compress(body, level)) / 1000:.0f} kB)"] = (
            lambda level=level: gzip.compress(body, level))
    print(f"on the {len(body) / 1e6:.2f} MB answer (median of 5, ms): "
          + "; ".join(f"{name} {1000 * timed(work, 5)[0]:.1f}" for name, work in runs.items()),
          flush=True)


def main() -> None:
    parser(__doc__).parse_args()
    with tempfile.TemporaryDirectory() as data_dir:
        process, url = serve([MECAPLAN, "serve", "--work-budget", "60", "--data-dir", data_dir])
        try:
            plans = sizes(url)
        finally:
            process.terminate()
            process.wait(timeout=30)
    costs(plans["segments 1000"])


if __name__ == "__main__":
    sys.exit(main())
