"""An AXI4-Lite slave in front of the accelerator's host bus, and the top level the Verilog,
Verilator and cocotb see.

Owns: the AXI4-Lite protocol (AMBA AXI4-Lite: independent AW/W/B and AR/R channels with
valid/ready handshakes) mapped onto `hdl.top.Accelerator`'s one-access-per-cycle word bus:
byte address = 4 x word address (bits [1:0] ignored), 32-bit writes (WSTRB is ignored:
every register and memory word is written whole), responses always OKAY. A write is accepted
when AWVALID and WVALID are both high and no write response is pending; a read when ARVALID
is high, no read data is pending and no write is accepted in that cycle (writes first).
Must not: decode registers (that is `hdl.top`), or import torch.

Ports (the cocotbext-axi `s_axil` prefix): s_axil_awaddr, _awprot, _awvalid, _awready,
_wdata, _wstrb, _wvalid, _wready, _bresp, _bvalid, _bready, _araddr, _arprot, _arvalid,
_arready, _rdata, _rresp, _rvalid, _rready; irq (level: STATUS.done & IRQ_ENABLE).
"""

from __future__ import annotations

from amaranth.hdl import Module, Signal
from amaranth.lib import wiring
from amaranth.lib.wiring import In, Out

from hdl.params import HOST_DATA_BITS
from hdl.top import ADDR_BITS, Accelerator

AXI_ADDR_BITS = ADDR_BITS + 2  # byte addresses
PREFIX = "s_axil"


def _ports() -> dict:
    a, d = AXI_ADDR_BITS, HOST_DATA_BITS
    spec = {"awaddr": In(a), "awprot": In(3), "awvalid": In(1), "awready": Out(1),
            "wdata": In(d), "wstrb": In(d // 8), "wvalid": In(1), "wready": Out(1),
            "bresp": Out(2), "bvalid": Out(1), "bready": In(1),
            "araddr": In(a), "arprot": In(3), "arvalid": In(1), "arready": Out(1),
            "rdata": Out(d), "rresp": Out(2), "rvalid": Out(1), "rready": In(1)}
    return {f"{PREFIX}_{k}": v for k, v in spec.items()}


class AxiLiteAccelerator(wiring.Component):
    """`Accelerator(target)` behind an AXI4-Lite slave; `irq` passes through."""

    def __init__(self, target):
        self.target = target
        super().__init__({**_ports(), "irq": Out(1)})

    def port(self, name: str):
        return getattr(self, f"{PREFIX}_{name}")

    def elaborate(self, platform):
        m = Module()
        m.submodules.core = core = Accelerator(self.target)
        p = self.port
        bvalid = Signal()
        rvalid = Signal()
        rdata = Signal(HOST_DATA_BITS, reset_less=True)
        read_wait = Signal()  # a read was issued to the core; its data arrives next cycle

        take_w = Signal()
        take_r = Signal()
        m.d.comb += [take_w.eq(p("awvalid") & p("wvalid") & ~bvalid),
                     take_r.eq(p("arvalid") & ~rvalid & ~read_wait & ~take_w)]
        m.d.comb += [p("awready").eq(take_w), p("wready").eq(take_w), p("arready").eq(take_r),
                     core.addr.eq(_word(p("awaddr"))), core.w_data.eq(p("wdata")),
                     core.w_en.eq(take_w), core.r_en.eq(take_r)]
        with m.If(take_r):
            m.d.comb += core.addr.eq(_word(p("araddr")))
        # write response
        with m.If(take_w):
            m.d.sync += bvalid.eq(1)
        with m.Elif(p("bready")):
            m.d.sync += bvalid.eq(0)
        # read data: the core answers one cycle after r_en; held until RREADY
        m.d.sync += read_wait.eq(take_r)
        with m.If(read_wait):
            m.d.sync += [rvalid.eq(1), rdata.eq(core.r_data)]
        with m.Elif(p("rready")):
            m.d.sync += rvalid.eq(0)
        m.d.comb += [p("bvalid").eq(bvalid), p("bresp").eq(0), p("rvalid").eq(rvalid), p("rdata").eq(rdata),
                     p("rresp").eq(0), self.irq.eq(core.irq)]
        return m


def _word(byte_addr):
    return byte_addr[2:AXI_ADDR_BITS]
