"""Shared pytest set-up: the sanitized suite runs only in its own process (see test_sanitized.py); the firmware boards (native and AVR), the simulated-board fixture and the skips for what is not built."""
import os
import signal

import pytest

from seagr.sim.simulator import BINARIES

collect_ignore = [] if os.environ.get("SEAGR_SANITIZED") == "1" else ["sanitized"]

# @pytest.mark.needs_<name>: skipped, with the reason, when that program is not built (make test builds them all)
NEEDS = {
    "needs_fwsim": (BINARIES["native"], "build/native/seagr-fwsim is not built (make sim)"),
    "needs_simavr": (BINARIES["avr"], "build/avr/seagr-simavr is not built (make sim firmware)"),
}
BOARD_SCENARIO = "0 distance 3500\n"  # nobody near: the sonar sees the far wall at 3.5 m


def pytest_configure(config):
    # A shell starts background jobs (make test &) with SIGINT ignored, and children inherit that: seagr-host would
    # never see the SIGINT that tests send it. A handler here is reset to the default in every child at exec.
    if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    for name, (_path, why) in NEEDS.items():
        config.addinivalue_line("markers", f"{name}: skip when {why}")
    config.addinivalue_line("markers", "sim_world(distance_mm=3500, host_online=True): how the sim fixture starts")


def pytest_runtest_setup(item):
    for mark in item.iter_markers():
        if mark.name in NEEDS and not NEEDS[mark.name][0].exists():
            pytest.skip(NEEDS[mark.name][1])


@pytest.fixture
def frames(tmp_path):
    """A folder with one empty-room JPEG: run needs a source; no badge, no face."""
    import cv2

    from seagr.sim.scene import background
    folder = tmp_path / "frames"
    folder.mkdir()
    cv2.imwrite(str(folder / "f0001.jpg"), background())
    return folder


@pytest.fixture
def sim(request):
    """The native simulated board (tests/fwsim.py) just powered on: nobody in front (3.5 m) and the host online,
    unless the test or its module says otherwise with @pytest.mark.sim_world(distance_mm=..., host_online=...)."""
    from fwsim import Sim

    world = request.node.get_closest_marker("sim_world")
    distance_mm, host_online = 3500, True
    if world is not None:
        distance_mm = world.kwargs.get("distance_mm", distance_mm)
        host_online = world.kwargs.get("host_online", host_online)
    s = Sim()
    s.distance(distance_mm)
    if host_online:
        s.hello()
    else:
        s.advance_ms(5)  # the boot frames on the wire
    return s


@pytest.fixture(params=["native", "avr"])
def board_kind(request) -> str:
    """Which board a test written once runs on: the native core (virtual time) or the AVR binary on simavr."""
    if request.param == "avr":
        from hil import require_binaries
        require_binaries()
    return request.param


@pytest.fixture
def open_board(board_kind, request):
    """open_board(scenario=BOARD_SCENARIO, **options): a started board of this test's kind (tests/board.py), closed,
    with its own checks, when the test opens the next one or ends (one board at a time: the native core's state is
    static, and a simavr left running would take a core from the next)."""
    import board as boards

    opened = []

    def start(scenario: str | None = BOARD_SCENARIO, **options):
        while opened:
            opened.pop().close()
        options.setdefault("label", request.node.name)
        b = boards.open_board(board_kind, scenario, **options)
        opened.append(b)
        return b

    yield start
    while opened:
        opened.pop().close()


@pytest.fixture
def board(open_board):
    """A board of this test's kind just started with nobody in front and the host silent (board.hello() brings it online)."""
    return open_board()
