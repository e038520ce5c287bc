"""Open the IMU source named on the command line (``--imu SPEC``).

    src = open_source("replay:upper.csv,forearm.csv", rig)
    src.start()

Forms: ``sim:<address>`` (simulated IMUs served by the emulator),
``replay:UPPER.csv,FOREARM.csv`` (MetaBase recordings in real time) and
``metawear:MAC1,MAC2`` (live sensors over BLE; ``metawear:`` alone takes the
rig's ``[imu]`` addresses). Upper arm first in every pair.
"""

from __future__ import annotations

from host.errors import UserError
from host.imu.source import AngleSource
from host.rig import Rig

SOURCE_FORMS = (
    "sim:<address>",
    "replay:UPPER.csv,FOREARM.csv",
    "metawear:MAC1,MAC2",
)


def _bad_spec(spec: str, why: str) -> UserError:
    return UserError(f"--imu {spec!r}: {why}; expected one of {', '.join(SOURCE_FORMS)}")


def split_spec(spec: str) -> tuple[str, str]:
    """``"kind:rest"`` -> (kind, rest), with a UserError listing the valid forms."""
    kind, sep, rest = spec.strip().partition(":")
    kind = kind.strip().lower()
    if not sep or kind not in ("sim", "replay", "metawear"):
        raise _bad_spec(spec, "unknown IMU source")
    return kind, rest.strip()


def check_closed_loop(spec: str, open_loop_replay: bool) -> None:
    """Refuse a recording as the feedback of a run unless the user said the loop is open.

    A replay's angles are not this arm's: the board would drive the actuators
    against a recording, blind to what the arm does.
    """
    kind, _rest = split_spec(spec)
    if kind == "replay" and not open_loop_replay:
        raise UserError(
            f"--imu {spec!r} replays a recording as the measured angles: the board would "
            "drive this arm blind to where it is; use --imu sim: or metawear: for "
            "feedback, or add --open-loop-replay to run the recording with the loop open"
        )


def open_source(spec: str, rig: Rig) -> AngleSource:
    """Build (not start) the AngleSource for ``spec``."""
    kind, rest = split_spec(spec)
    if kind == "sim":
        if not rest:
            raise _bad_spec(spec, "sim needs the emulator's address")
        from host.sim.client import open_sim_source

        source: AngleSource = open_sim_source(rest, rig)
        return source
    if kind == "replay":
        from host.imu.replay import open_replay_source

        return open_replay_source(rest, rig)
    from host.imu.ble import open_metawear_source

    return open_metawear_source(rest, rig)
