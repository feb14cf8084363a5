"""The emulator loads every compiled kernel before it serves: none is compiled or loaded in its first cycles.

A numba kernel is compiled (or read from its cache) on its first call. Called in the first tick, right after the
emulator logs "serving", it stalled the emulator's loop there: ~0.3 s on the idle machine (its first
``encoder_count`` call, cache warm), longer under load, during which neither a frame nor a stop is served (a
parent's death under two CPU hogs went unanswered for 5 s). Each profile's first cycles run in a fresh interpreter
(no other test has loaded anything there), and no jitted function may gain a signature.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

FIRST_CYCLES = """
import json, sys
import can
from numba.core.registry import CPUDispatcher
from hil_protocol import Codec, ForceCommand
from plant_emulator.config import EmulatorSettings
from plant_emulator.emulator import PlantEmulator


def loaded_signatures():
    return {
        f"{name}.{attr}": len(value.signatures)
        for name, module in list(sys.modules.items())
        if name.split(".")[0] in ("cartpole", "hil_protocol", "plant_emulator")
        for attr, value in list(vars(module).items())
        if isinstance(value, CPUDispatcher)
    }


settings = EmulatorSettings(profile=sys.argv[1], rate_hz=100.0)
with can.Bus(interface="virtual", channel="warm-start-" + sys.argv[1]) as bus:
    emulator = PlantEmulator(bus, settings)
    before = loaded_signatures()
    profile = emulator.profile
    profile.publish_status(0.0)
    profile.tick(0.0)
    if sys.argv[1] == "native":  # enable: the plant is released and integrates with a force
        codec = Codec(settings.bus.node_id, settings.bus.native_base_id, session_nonce=profile.session_nonce)
        profile.handle(codec.encode(ForceCommand(0.0, enable=False, counter=0)), 0.005)
        profile.handle(codec.encode(ForceCommand(1.0, enable=True, counter=1)), 0.01)
        assert emulator.drive.applied_force_n == 1.0, emulator.drive
    for k in range(2, 6):
        profile.tick(0.01 * k)
    profile.publish_status(0.06)
    after = loaded_signatures()
print(json.dumps({"before": before, "after": after}))
"""


@pytest.mark.parametrize("profile", ["native", "odrive", "cia402"])
def test_no_kernel_is_compiled_or_loaded_in_the_emulators_first_cycles(profile: str) -> None:
    process = subprocess.run(
        [sys.executable, "-c", FIRST_CYCLES, profile], capture_output=True, text=True, timeout=300, check=False
    )
    assert process.returncode == 0, process.stderr
    signatures = json.loads(process.stdout.splitlines()[-1])
    assert signatures["before"], "no jitted function found: the check would see nothing"
    gained = {
        name: (signatures["before"].get(name, 0), count)
        for name, count in signatures["after"].items()
        if count > signatures["before"].get(name, 0)
    }
    assert not gained, f"loaded in the first cycles, after 'serving': {gained}"
