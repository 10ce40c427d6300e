"""The ARM-side controller loop, state estimation, the simulated MAVLink vehicle (SITL) and
the flight runner.

Flies int16 bundles through the golden model or the RTL simulation; talks MAVLink with
pymavlink (`mavlink_datagram`: whole datagrams of unsigned MAVLink 2 frames decoded at once,
for both sides; `signing`: the MAVLink 2 signing key; `compiled`: the optional numba
compilation of the per-step float kernels, with the same functions as Python as the
fallback). Never imports torch, train or hwr: it must run where only numpy exists.
"""
