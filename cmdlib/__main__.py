"""``python -m cmdlib``: see :mod:`cmdlib.cli` (an interrupt while it is imported is one line, too)."""

import sys

_INTERRUPTED = 130  # cmdlib.cli.common.EXIT_INTERRUPTED, spelled here for an interrupt before it is imported


def _exit(status: int):
    """Exit with ``status``.  After an interrupt, first clear CPython's "unhandled interrupt" flag:
    an interrupt that arrived inside string code run by ``exec``/``eval`` (scipy's array-API shim,
    numpy's f2py, while they are imported) sets it even when it was handled, and ``python -m``
    then ends by SIGINT (exit -2) instead of ``status``; running string code again clears it."""
    if "signal" in globals():
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # the run is over: a late interrupt prints nothing
    if status == _INTERRUPTED:
        exec("")
    sys.exit(status)


try:
    import signal

    from cmdlib.cli import main
except KeyboardInterrupt:
    print("cmdlib: interrupted", file=sys.stderr)
    _exit(_INTERRUPTED)

if __name__ == "__main__":
    try:
        status = main()
    except KeyboardInterrupt:
        print("cmdlib: interrupted", file=sys.stderr)
        status = _INTERRUPTED
    _exit(status)
