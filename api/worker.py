"""The worker process of one run (child side): executes the run and reports back over a queue.

It runs in a process of its own (spawn context), so nothing the web server does can stall the control loop.
Messages to the service go through a multiprocessing queue, whose feeder thread means a slow reader never
blocks the loop. A one-way pipe from the service carries the stop request; its end-of-file, when the service
dies, also stops the run in a controlled way (force ramped to zero) instead of leaving it orphaned.
"""

from __future__ import annotations

import signal
import threading
import traceback
from multiprocessing.connection import Connection
from multiprocessing.queues import Queue
from pathlib import Path
from typing import Any

from fasmc_hil.config import RunConfig

STOP_MESSAGE = "stop"


def _stop_on_request(stop_reader: Connection, stop: threading.Event, queue: Queue) -> None:
    """Set `stop` on a stop message, or when the service end of the pipe closes (the service died)."""
    try:
        stop_reader.recv()
    except EOFError:
        queue.cancel_join_thread()  # nobody reads any more: do not wait for the queue at exit
    stop.set()


def run_worker(config_json: str, run_dir: str, stop_reader: Connection, queue: Queue) -> None:
    """Process entry point: run `execute_run` once and send ("result", metrics) or ("error", text) last."""
    from fasmc_hil.run import RunCallbacks, execute_run  # only the worker imports the run stack

    stop = threading.Event()
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C on the service: the service stops us, gracefully
    signal.signal(signal.SIGTERM, lambda _signum, _frame: stop.set())
    threading.Thread(target=_stop_on_request, args=(stop_reader, stop, queue), daemon=True).start()

    def send(*message: Any) -> None:
        queue.put(message)

    callbacks = RunCallbacks(
        on_state=lambda state, reason: send("state", state, reason),
        on_telemetry=lambda sample: send("telemetry", sample),
        on_metrics=lambda snapshot: send("metrics", snapshot),
    )
    try:
        result = execute_run(RunConfig.model_validate_json(config_json), Path(run_dir), stop, callbacks)
        send("result", result)
    except BaseException as exc:  # reported to the service as the reason the run failed
        send("error", "".join(traceback.format_exception_only(exc)).strip())
        raise
    finally:
        queue.close()
        queue.join_thread()
