"""Vendor DAQs as rig backends, one module per vendor: :mod:`.labjack` (a LabJack
T-series through LJM, paced by the host) and :mod:`.nidaq` (an NI device through
NI-DAQmx, on the device's clock); :mod:`.common` holds their URL options and the DAC
code -> volts rule, :mod:`.pacing` the host clock.

Both are optional extras (``pip install 'ballscrew-cosim[labjack]'`` or ``[nidaqmx]``,
plus the vendor's own driver library); their Python modules are imported in ``open()``
only, and an absent module or driver library is a :class:`UsageError` that says what to
install. Like every backend (hardware.backends) they move raw values: a signed DAC code
in, the encoder's 32-bit counter register out. Scaling, limits, the observer and the
overrun policy stay in the adapter (hardware.adapter). They import the device interface
(hardware.device) only, not the DCP package.

URLs (``cosim hil SYSTEM --rig URL``; options are URL query parameters)::

    labjack://ANY                       the first LabJack found
    labjack://T7/470012345?dac=DAC0&enable=FIO2&counter=DIO0&dac_offset=2.5&v_max=2.5&watchdog=1
    nidaqmx://Dev1?counter=ctr0&ao=ao0&enable=port0/line0&clock=/Dev1/PFI0

A new vendor: a module here with a RigBackend subclass whose constructor checks the
URL's options (no I/O), and one line in :func:`open_vendor_backend`.
"""
from __future__ import annotations

from orchestrator.cosim.errors import UsageError

from ..device import RigBackend
from .common import DacMap
from .labjack import LABJACK_INSTALL, LabJackBackend
from .nidaq import NIDAQMX_INSTALL, NidaqmxBackend
from .pacing import HostClock, sleep_until

__all__ = ["open_vendor_backend", "LabJackBackend", "NidaqmxBackend", "DacMap", "HostClock", "sleep_until",
           "LABJACK_INSTALL", "NIDAQMX_INSTALL"]

BACKENDS = {"labjack": LabJackBackend, "nidaqmx": NidaqmxBackend}


def open_vendor_backend(scheme: str, where: str, query: dict[str, str], url: str) -> RigBackend:
    """The backend for a ``labjack://`` or ``nidaqmx://`` rig URL, not yet opened (options
    are checked here; the vendor module is imported by ``open``)."""
    if scheme not in BACKENDS:
        raise UsageError(f"--rig {url}: {scheme}:// is not a vendor DAQ; use {' or '.join(s + '://' for s in BACKENDS)}")
    return BACKENDS[scheme](url, where, query)
