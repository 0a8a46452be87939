"""loaderhil gateway: CAN I/O, the real-time loop, the ECM emulator and recording."""
from importlib import metadata as _md

from gateway import native as _native

# the hot path compiled by mypyc when it was built from these very sources (gateway/native.py)
_native.install()

try:
    __version__ = _md.version("loaderhil")
except _md.PackageNotFoundError:  # running from a source tree without install
    __version__ = "0.0.0+src"
