"""`fasmc-hil run`: configuration errors name the field, the table, exit codes, Ctrl-C and a killed process."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import cantools
import pytest

from fasmc_hil.cli import main as cli_main
from hil_protocol.codec import load_database

REPO = Path(__file__).resolve().parents[1]


#: The paper's case, one option set away from the defaults (the cart loop on a ±0.4 m track): these tests are
#: about the command line, written for u7 from (0.5, 0.8) on an infinite track. A later --x0 wins.
PAPER_CASE = ["--controller", "u7", "--x0", "0.5", "0.8", "--set", "emulator.track_half_length_m=null"]


def cli_command(*args: str) -> list[str]:
    channel = f"cli-{uuid.uuid4().hex[:12]}"
    return [sys.executable, "-m", "fasmc_hil.cli", "run", "--channel", channel, *PAPER_CASE, *args]


def start_cli(*args: str) -> subprocess.Popen[str]:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.Popen(
        cli_command(*args), cwd=REPO, env=env, text=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )


def wait_for_rows(trace: Path, rows: int, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if trace.exists() and trace.read_text().count("\n") > rows:
            return
        time.sleep(0.1)
    raise AssertionError(f"{trace} did not reach {rows} rows")


@pytest.mark.parametrize(
    ("args", "field"),
    [
        (["--force-limit", "-5"], "safety.force_limit_n"),
        (["--rate", "0"], "rate_hz"),
        (["--controller", "u9"], "controller.name"),
        (["--x0", "0.6", "0.0"], "x0[0] = 0.6 must lie inside the constraint"),
        (["--x0", "nan", "0.5"], "x0.0: Input should be a finite number"),
        (["--no-emulator"], "attach) needs a real bus"),
        (["--set", "safety.bogus=1"], "safety.bogus"),
        (["--override", "nonsense"], "--override expects NAME=VALUE"),
    ],
)
def test_bad_options_exit_2_naming_the_field(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str], field: str
) -> None:
    assert cli_main(["run", "--out", str(tmp_path / "run"), *args]) == 2
    assert field in capsys.readouterr().err
    assert not (tmp_path / "run").exists(), "nothing runs on a bad configuration"


def test_a_run_prints_the_metrics_table_and_exits_0(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    code = cli_main(
        [
            "run",
            *PAPER_CASE,
            "--x0",
            "0.3",
            "0.5",
            "--duration",
            "1",
            "--channel",
            f"cli-{uuid.uuid4().hex[:8]}",
            "--out",
            str(out),
        ]
    )
    table = capsys.readouterr().out
    assert code == 0
    for label in (
        "outcome",
        "max |x1| (rad)",
        "time to |s| ≤ 0.1 for good (s)",
        "period error p50/p99/max (µs)",
        "compute p50/p99/max (µs)",
        "overruns",
        "frames lost / rejected",
        "safety interventions",
    ):
        assert label in table
    assert "completed" in table
    assert json.loads((out / "metrics.json").read_text())["outcome"] == "completed"


def test_a_tripped_run_exits_1_and_shows_the_fault(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    code = cli_main(
        [
            "run",
            *PAPER_CASE,
            "--force-limit",
            "30",
            "--duration",
            "1",
            "--channel",
            f"cli-{uuid.uuid4().hex[:8]}",
            "--no-plots",
            "--out",
            str(out),
        ]
    )
    table = capsys.readouterr().out
    assert code == 1
    assert "faulted" in table and "CONSTRAINT" in table
    assert json.loads((out / "config.json").read_text())["record_plots"] is False
    assert json.loads((out / "metrics.json").read_text())["outcome"] == "faulted"
    assert not (out / "plots").exists(), "--no-plots writes no plots"


def test_sigint_makes_a_controlled_stop_and_exits_3(tmp_path: Path) -> None:
    out = tmp_path / "run"
    process = start_cli("--x0", "0.3", "0.5", "--duration", "60", "--out", str(out))
    try:
        wait_for_rows(out / "trace.csv", 300)
        process.send_signal(signal.SIGINT)
        stdout, stderr = process.communicate(timeout=60)
    finally:
        process.kill()
    assert process.returncode == 3, stderr
    assert "stopped" in stdout
    assert json.loads((out / "metrics.json").read_text())["outcome"] == "stopped"


def test_a_killed_run_leaves_its_data_up_to_that_moment(tmp_path: Path) -> None:
    out = tmp_path / "run"
    process = start_cli("--x0", "0.3", "0.5", "--duration", "60", "--out", str(out))
    try:
        wait_for_rows(out / "trace.csv", 800)
        time.sleep(1.2)  # past one metrics.json rewrite
        process.kill()
        process.wait(timeout=30)
    finally:
        process.kill()
    lines = (out / "trace.csv").read_text().splitlines()
    assert len(lines) > 800
    complete_rows = [line for line in lines[1:] if line.count(",") == lines[0].count(",")]
    assert len(complete_rows) >= len(lines) - 2
    events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    assert "ENABLED" in [e.get("state") for e in events]
    assert json.loads((out / "metrics.json").read_text())["outcome"] == "running"
    database = load_database()
    with open(out / "can.log") as log:
        entries = list(cantools.logreader.Parser(log))
    assert len(entries) > 1_500
    for entry in entries:
        database.decode_message(entry.frame_id, entry.data)
