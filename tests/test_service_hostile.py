"""The real ``failsafe serve`` against hostile input: lone surrogates, auth before parsing, large invalid bodies."""

from __future__ import annotations

import json

import httpx
import pytest

from scenarios import library_paths
from server.testing import running_server

LIBRARY = sorted(library_paths())
POST_PATHS = ("/v1/fail-safe", "/v1/primitives", "/v1/braking-area", "/v1/batch", "/v1/verify")
JSON = {"content-type": "application/json"}


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    log_path = tmp_path_factory.mktemp("server") / "server.log"
    with running_server({"FAILSAFE_API_KEY": ""}, workers=2, log_path=log_path) as base:
        yield base, log_path


@pytest.fixture(scope="module")
def keyed_server():
    with running_server({"FAILSAFE_API_KEY": "sesame"}, workers=1) as base:
        yield base


@pytest.mark.parametrize("path", POST_PATHS)
def test_lone_surrogate_is_a_422_on_every_post_endpoint(server, path):
    base, _ = server
    with httpx.Client(base_url=base, timeout=60.0) as client:
        response = client.post(path, content=b'{"name": "\\ud800"}', headers=JSON)
    assert response.status_code == 422, response.text
    assert "surrogate" in response.json()["message"]


def test_lone_surrogate_inside_a_valid_scenario_is_a_422(server):
    base, _ = server
    text = LIBRARY[0].read_text().replace('"name": "', '"name": "\\udc00', 1)
    with httpx.Client(base_url=base, timeout=60.0) as client:
        response = client.post("/v1/fail-safe", content=text.encode(), headers=JSON)
    assert response.status_code == 422, response.text


def test_a_client_without_key_gets_401_before_any_body_error(keyed_server):
    with httpx.Client(base_url=keyed_server, timeout=60.0) as client:
        for body in (b"{not json", b'{"name": "\\ud800"}', b"\xff\xfe"):
            response = client.post("/v1/fail-safe", content=body, headers=JSON)
            assert response.status_code == 401, response.text
        keyed = client.post("/v1/fail-safe", content=b"{not json", headers={**JSON, "X-API-Key": "sesame"})
        assert keyed.status_code == 422, keyed.text


def test_large_invalid_body_is_refused_with_the_field(server):
    base, _ = server
    document = json.loads(LIBRARY[0].read_text())
    document["obstacles"] = [{"id": f"o{i}", "shape": {"type": "circle", "radius": -1.0}} for i in range(2000)]
    with httpx.Client(base_url=base, timeout=60.0) as client:
        response = client.post("/v1/fail-safe", json=document)
        assert response.status_code == 422, response.text
        assert response.json()["detail"][0]["field"].startswith("obstacles")
        fine = client.post("/v1/fail-safe", content=LIBRARY[0].read_bytes(), headers=JSON)
        assert fine.status_code == 200, fine.text


def test_interval_speeds_are_bounded_and_limits_are_exact(server):
    base, _ = server
    state = {"x": 0.0, "y": 0.0, "psi": 0.0, "v": 10.0, "yaw_rate": 0.0}
    body = {"vehicle": {"preset": "ford_escort"}, "state": state, "intervals": {"v0": [1.0, 1e6]}}
    document = {**json.loads(LIBRARY[0].read_text()), "options": {"budget_ms": 2000.0001}}
    with httpx.Client(base_url=base, timeout=60.0) as client:
        area = client.post("/v1/braking-area", json=body)
        assert area.status_code == 422, area.text[:300]
        assert area.json()["detail"][0]["field"].startswith("intervals.v0")
        budget = client.post("/v1/fail-safe", json=document)
        assert budget.status_code == 422 and "2000.0001" in budget.json()["message"], budget.text
        beyond = client.post("/v1/fail-safe", json={**document, "options": {"budget_ms": 70000}})
        assert beyond.status_code == 422, beyond.text
        assert beyond.json()["detail"][0]["limit"] == 2000.0 and "60000" not in beyond.text, beyond.text
        preset = client.post("/v1/fail-safe", json={**document, "vehicle": {"preset": "ford_escort", "length": 0}})
        assert preset.status_code == 422 and preset.json()["detail"][0]["field"] == "vehicle.length", preset.text
