"""Pin and clock constraints (.lpf) of real ECP5 boards, from amaranth-boards' definitions.

Owns: `lpf_text` (the constraint file of the array's top for one board: the clock on the
board's oscillator pin with its frequency, reset on a push button, the interrupt on an LED)
and `BOARDS` (name -> amaranth-boards platform, the matching `rtl synth --device`). The
AXI4-Lite slave's ports stay unconstrained: on a board they are meant for an on-chip host
(a soft CPU or a bus bridge instantiated next to the array), not for pins.
Must not: import torch; run any tool.
"""

from __future__ import annotations

import importlib

from uav.errors import InputError

# name -> (amaranth_boards module, platform class, rtl synth device)
BOARDS = {
    "ulx3s-25f": ("amaranth_boards.ulx3s", "ULX3S_25F_Platform", "ecp5-25k"),
    "ulx3s-45f": ("amaranth_boards.ulx3s", "ULX3S_45F_Platform", "ecp5-45k"),
    "ulx3s-85f": ("amaranth_boards.ulx3s", "ULX3S_85F_Platform", "ecp5-85k"),
}
RESET_BUTTON = ("button_fire", 0)  # active high (pull-down) on the ULX3S
IRQ_LED = ("led", 0)


def platform(board: str):
    if board not in BOARDS:
        raise InputError(f"unknown board {board!r}; choose one of {', '.join(BOARDS)}")
    module, cls, _ = BOARDS[board]
    try:
        mod = importlib.import_module(module)
    except ImportError:
        raise InputError("amaranth-boards is not installed (pip install 'edgeflight[hdl]')") from None
    return getattr(mod, cls)()


def _pin(plat, name: str, number: int) -> tuple:
    res = plat.lookup(name, number)
    pins = res.ios[0]
    return pins.names[0], dict(res.attrs), getattr(res, "clock", None)


def lpf_text(board: str, freq_mhz: float | None = None, port_clk: str = "clk", port_rst: str = "rst",
             port_irq: str = "irq") -> str:
    """The .lpf of the array's top (`hdl.synth.TOP`) on `board`; the clock constraint is
    `freq_mhz` (the array's clock, e.g. from a PLL) or else the board oscillator's frequency."""
    plat = platform(board)
    clk_pin, clk_attrs, clock = _pin(plat, plat.default_clk, 0)
    rows = [f"# {board}: {plat.device} {plat.package} (amaranth-boards {type(plat).__name__})",
            "# AXI4-Lite ports unconstrained: they connect to an on-chip host, not to pins"]
    for port, (pin, attrs) in ((port_clk, (clk_pin, clk_attrs)), (port_rst, _pin(plat, *RESET_BUTTON)[:2]),
                               (port_irq, _pin(plat, *IRQ_LED)[:2])):
        rows.append(f'LOCATE COMP "{port}" SITE "{pin}";')
        if attrs:
            rows.append(f'IOBUF PORT "{port}" ' + " ".join(f"{k}={v}" for k, v in sorted(attrs.items())) + ";")
    mhz = freq_mhz if freq_mhz is not None else clock.frequency / 1e6
    rows.append(f"# clock: board oscillator {clock.frequency / 1e6:g} MHz; constrained at {mhz:g} MHz")
    rows.append(f'FREQUENCY PORT "{port_clk}" {mhz:g} MHZ;')
    return "\n".join(rows) + "\n"


def board_device(board: str) -> str:
    if board not in BOARDS:
        raise InputError(f"unknown board {board!r}; choose one of {', '.join(BOARDS)}")
    return BOARDS[board][2]


def check_device(board: str, device: str) -> None:
    """InputError (one line) unless `board` carries the part `device`."""
    if board_device(board) != device:
        raise InputError(f"board {board!r} carries an {board_device(board)}, not the --device {device}")
