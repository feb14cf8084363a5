"""Findings of the reliability issue (service half), each reproduced against the real app (FastAPI TestClient
in process, real worker processes, real SQLite) or the real service under uvicorn: validation at the door,
bounded HTTP metric labels, the Host allow-list, stop in every state, limits on runs and real-time options."""

from __future__ import annotations

import argparse
import contextlib
import multiprocessing
import multiprocessing.context
import multiprocessing.process
import threading
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest
from api_testing import FINAL_STATES, run_config, wait_for, wait_for_state
from fastapi.testclient import TestClient

from api import cli
from api.app import create_app
from api.settings import ApiSettings, check_bind_allowed
from fasmc_hil.run_cli import build_config, configure

PROBLEM = "application/problem+json"
LOOPBACK_URL = "http://127.0.0.1"


def _settings(tmp_path: Path, **overrides: object) -> ApiSettings:
    return ApiSettings(db_path=tmp_path / "runs.sqlite3", runs_dir=tmp_path / "runs", **overrides)


@pytest.fixture
def client(tmp_path: Path) -> Iterator[TestClient]:
    with TestClient(create_app(_settings(tmp_path)), base_url=LOOPBACK_URL) as test_client:
        yield test_client


def _channel() -> str:
    return f"hard-{uuid.uuid4().hex[:8]}"


# --- finding 11: validation at the door --------------------------------------------------------------------

LATE_FAILURES = [
    (b'{"x0": [NaN, 0.0]}', "x0.0", "finite_number"),
    (b'{"x0": [0.3, Infinity]}', "x0.1", "finite_number"),
    (b'{"x0": [0.3, 1e300]}', "x0.1", "less_than_equal"),
    (b'{"duration_s": true}', "duration_s", "float_type"),
    (b'{"rate_hz": true}', "rate_hz", "float_type"),
    (b'{"bus": {"interface": "nosuchbus"}}', "bus.interface", "value_error"),
    (b'{"controller": {"name": "u7", "overrides": {"beta2": NaN}}}', "controller.overrides.beta2", "less_than_equal"),
    (
        b'{"controller": {"name": "u7", "overrides": {"beta2": Infinity}}}',
        "controller.overrides.beta2",
        "less_than_equal",
    ),
    (
        b'{"controller": {"name": "u7", "overrides": {"nonsense": 1}}}',
        "controller.overrides.nonsense",
        "extra_forbidden",
    ),
]


@pytest.mark.parametrize(("content", "field", "error_type"), LATE_FAILURES)
def test_what_a_worker_would_reject_is_422_at_the_door(
    client: TestClient, content: bytes, field: str, error_type: str
) -> None:
    response = client.post("/runs", content=content, headers={"content-type": "application/json"})
    assert response.status_code == 422, response.text
    assert response.headers["content-type"] == PROBLEM
    assert (field, error_type) in {(e["field"], e["type"]) for e in response.json()["errors"]}, response.json()
    assert client.get("/runs").json()["total"] == 0


def test_a_whitespace_token_does_not_open_a_non_loopback_bind() -> None:
    with pytest.raises(ValueError, match="without FASMC_API_TOKEN"):
        check_bind_allowed("0.0.0.0", "   ")
    assert ApiSettings(token="  \t ").token_value is None


def test_an_empty_host_variable_is_a_one_line_error(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv("FASMC_API_HOST", "")
    assert cli.main(argparse.Namespace(host=None, port=0, log_level="warning")) == 2
    error = capsys.readouterr().err.strip()
    assert "host" in error and "Traceback" not in error and len(error.splitlines()) == 1, error


def _run_args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    configure(parser)
    return parser.parse_args(list(argv))


def test_set_null_on_the_command_line_is_applied_not_ignored() -> None:
    assert build_config(_run_args("--set", "loop.realtime_priority=null")).loop.realtime_priority is None
    refused = _run_args("--set", "duration_s=null")
    with pytest.raises(ValueError, match="duration_s"):
        build_config(refused)


# --- finding 6: bounded HTTP metric labels -------------------------------------------------------------------


def test_unknown_http_methods_do_not_become_metric_labels(client: TestClient) -> None:
    for i in range(200):
        client.request(f"X{i:04d}", "/runs")
    text = client.get("/metrics").text
    assert "X0001" not in text and "X0199" not in text
    assert 'fasmc_http_requests_total{method="other",route="/runs",status="405"} 200.0' in text
    methods = {line.split('method="')[1].split('"')[0] for line in text.splitlines() if 'method="' in line}
    assert methods <= {"GET", "HEAD", "POST", "PUT", "DELETE", "PATCH", "OPTIONS", "other"}, methods


# --- finding 7: Host-header allow-list (DNS rebinding) -------------------------------------------------------


def test_a_foreign_host_header_is_refused_before_any_route(client: TestClient) -> None:
    foreign = client.post("/runs", json=run_config(_channel()), headers={"Host": "attacker.example"})
    assert foreign.status_code == 421, foreign.text
    assert foreign.headers["content-type"] == PROBLEM
    assert client.get("/runs").json()["total"] == 0
    for host in ("127.0.0.1:8000", "localhost", "localhost:1234", "[::1]:8000"):
        assert client.get("/healthz", headers={"Host": host}).status_code == 200, host


def test_the_host_allow_list_is_configurable(tmp_path: Path) -> None:
    settings = _settings(tmp_path, allowed_hosts=["rig.lab.example"])
    with TestClient(create_app(settings), base_url="http://rig.lab.example") as client:
        assert client.get("/healthz").status_code == 200
        assert client.get("/healthz", headers={"Host": "127.0.0.1"}).status_code == 421


# --- finding 5: a stop is honoured in every state ------------------------------------------------------------


def test_a_stop_sent_while_the_run_is_queued_is_honoured(client: TestClient) -> None:
    """A stop must reach a run before it runs: while it is `queued` (recorded, its worker being spawned) or
    `starting` (the worker importing): every stop sent while the listing showed the run in one of those states
    must end it, long before its 60 s duration. The queued window is short (how often a listing catches it is
    up to the machine), the starting window lasts the worker's imports: up to 10 starts, until 3 were caught."""
    caught: list[tuple[str, str]] = []
    for _attempt in range(10):
        channel = _channel()
        started: list = []
        poster = threading.Thread(
            target=lambda out, body: out.append(client.post("/runs", json=body)),
            args=(started, run_config(channel, duration_s=60.0)),
        )
        poster.start()
        stopped: tuple[str, str] | None = None
        while stopped is None and (poster.is_alive() or before_running(started, client)):
            for state in ("queued", "starting"):
                for item in client.get("/runs", params={"state": state}).json()["items"]:
                    if stopped is None and item["bus"].endswith(channel):
                        stop = client.post(f"/runs/{item['id']}/stop")
                        assert stop.status_code == 202, stop.text
                        stopped = (item["id"], state)
        poster.join(60)
        assert started and started[0].status_code == 201, started
        run_id = started[0].json()["id"]
        if stopped is None:
            client.post(f"/runs/{run_id}/stop")  # the run won the race this time: stop it after all
        else:
            caught.append(stopped)
        final = wait_for_state(client, run_id, FINAL_STATES, timeout_s=50.0)
        assert final["state"] == "stopped", final
        if len(caught) == 3:
            break
    assert caught, "never saw a run in state queued or starting"


def test_a_stop_sent_while_the_worker_is_still_being_spawned_is_honoured(
    client: TestClient, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Finding 5 without the race: the real worker's spawn is held (as a loaded machine holds it) until a stop
    was sent to the run that the listing shows `queued`; the run must then end `stopped`, long before its 60 s.
    (Before the fix the stop found no active run, got its 202 and was lost: the run ran its 60 s.)"""
    spawn_held = threading.Event()
    release_spawn = threading.Event()
    real_start = multiprocessing.context.SpawnProcess.start

    def held_start(process: multiprocessing.process.BaseProcess) -> None:
        spawn_held.set()
        assert release_spawn.wait(30.0), "the test never released the spawn"
        real_start(process)

    monkeypatch.setattr(multiprocessing.context.SpawnProcess, "start", held_start)
    channel = _channel()
    started: list = []
    poster = threading.Thread(
        target=lambda: started.append(client.post("/runs", json=run_config(channel, duration_s=60.0)))
    )
    poster.start()
    try:
        assert spawn_held.wait(30.0), "the worker was never spawned"
        (queued,) = client.get("/runs", params={"state": "queued"}).json()["items"]
        assert queued["bus"].endswith(channel)
        stop = client.post(f"/runs/{queued['id']}/stop")
        assert stop.status_code == 202, stop.text
    finally:
        release_spawn.set()
        poster.join(30.0)
    assert started and started[0].status_code == 201, started
    final = wait_for_state(client, queued["id"], FINAL_STATES, timeout_s=40.0)
    assert final["state"] == "stopped", final


def before_running(started: list, client: TestClient) -> bool:
    """True while the posted run (a 201) is still queued or starting: a stop can still be caught before it runs."""
    if not started or started[0].status_code != 201:
        return False
    return client.get(f"/runs/{started[0].json()['id']}").json()["state"] in ("queued", "starting")


# --- finding 9: limits on concurrent runs and on real-time options -------------------------------------------


def test_concurrent_runs_are_limited_with_a_clear_problem(tmp_path: Path) -> None:
    with TestClient(create_app(_settings(tmp_path, max_active_runs=2)), base_url=LOOPBACK_URL) as client:
        first = client.post("/runs", json=run_config(_channel(), duration_s=60.0)).json()["id"]
        second = client.post("/runs", json=run_config(_channel(), duration_s=60.0)).json()["id"]
        third = client.post("/runs", json=run_config(_channel(), duration_s=60.0))
        assert third.status_code == 429, third.text
        assert third.headers["content-type"] == PROBLEM and "2" in third.json()["detail"]
        assert third.json()["type"].endswith("too-many-runs")
        assert client.get("/runs").json()["total"] == 2
        for run_id in (first, second):
            client.post(f"/runs/{run_id}/stop")
        for run_id in (first, second):
            wait_for_state(client, run_id, FINAL_STATES)
        # the limit counts live workers: a run's worker exits just after its final state is recorded
        wait_for(lambda: not client.get("/healthz").json()["active_runs"], 30.0, "the workers to exit")
        fourth = client.post("/runs", json=run_config(_channel(), duration_s=60.0))
        assert fourth.status_code == 201, fourth.text
        client.post(f"/runs/{fourth.json()['id']}/stop")
        wait_for_state(client, fourth.json()["id"], FINAL_STATES)


RAISED_REALTIME = [
    ({"loop": {"realtime_priority": 99}}, "loop.realtime_priority"),
    ({"rate_hz": 1000.0, "loop": {"spin_window_s": 0.01}}, "loop.spin_window_s"),
    ({"loop": {"cpu_affinity": 0}}, "loop.cpu_affinity"),
]


@pytest.mark.parametrize(("extra", "field"), RAISED_REALTIME)
def test_raised_realtime_options_need_the_token(tmp_path: Path, extra: dict, field: str) -> None:
    config = {**run_config(_channel(), duration_s=60.0), **{k: v for k, v in extra.items() if k != "loop"}}
    config["loop"] = extra.get("loop", {})
    with TestClient(create_app(_settings(tmp_path)), base_url=LOOPBACK_URL) as open_client:
        refused = open_client.post("/runs", json=config)
        assert refused.status_code == 403, refused.text
        assert refused.headers["content-type"] == PROBLEM and field in refused.json()["detail"]
        assert open_client.get("/runs").json()["total"] == 0
    token = "rt-token"
    with TestClient(create_app(_settings(tmp_path, token=token)), base_url=LOOPBACK_URL) as client:
        accepted = client.post("/runs", json=config, headers={"Authorization": f"Bearer {token}"})
        assert accepted.status_code == 201, accepted.text
        run_id = accepted.json()["id"]
        client.post(f"/runs/{run_id}/stop", headers={"Authorization": f"Bearer {token}"})
        wait_for_state(client, run_id, FINAL_STATES)


def test_default_realtime_options_need_no_token(client: TestClient) -> None:
    response = client.post("/runs", json=run_config(_channel(), duration_s=60.0))
    assert response.status_code == 201, response.text
    run_id = response.json()["id"]
    client.post(f"/runs/{run_id}/stop")
    assert wait_for_state(client, run_id, FINAL_STATES)["state"] == "stopped"
    wait_for(lambda: not client.get("/healthz").json()["active_runs"], 30.0, "the run to leave the active set")


# --- finding 10: a worker that ignores a stop is killed --------------------------------------------------------


def test_a_frozen_worker_is_killed_after_the_stop_bound_and_recorded_so(tmp_path: Path) -> None:
    import os
    import signal

    settings = _settings(tmp_path, worker_kill_after_s=1.0)
    with TestClient(create_app(settings), base_url=LOOPBACK_URL) as client:
        run_id = client.post("/runs", json=run_config(_channel(), duration_s=60.0)).json()["id"]
        record = wait_for_state(client, run_id, {"running"})
        worker_pid = int(next(c for c in record["history"] if c["state"] == "starting")["reason"].split()[2])
        os.kill(worker_pid, signal.SIGSTOP)
        try:
            assert client.post(f"/runs/{run_id}/stop").status_code == 202
            final = wait_for_state(client, run_id, FINAL_STATES, timeout_s=30.0)
        finally:
            with contextlib.suppress(ProcessLookupError):
                os.kill(worker_pid, signal.SIGKILL)
        assert final["state"] == "failed" and "did not end after a stop" in final["fault_reason"], final
        assert "killed" in final["fault_reason"]
