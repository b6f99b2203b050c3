"""Test-session settings shared by every test file."""

import os
import traceback

import pytest

# One BLAS thread per process: on a 2-core machine shared with other work, OpenBLAS's default of one
# thread per core stalls (GP training at n = 200 measured 50 s against 0.5 s single-threaded). This takes
# effect only when numpy has not been imported yet, which holds when pytest loads this file first.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


@pytest.hookimpl(tryfirst=True)
def pytest_pyfunc_call(pyfuncitem):
    """Run a test marked ``isolated`` in a forked child process.

    The pythonfmu and pythonfmu3 co-simulation FMUs of ``tests/thirdparty`` run an embedded Python
    interpreter inside the FMU's library; loaded into a Python process (fmpy's), they leave objects whose
    references are broken, and a later garbage collection in the same process can crash
    (a segmentation fault in ``visit_decref`` on a ``PendulumSlave`` instance, seen in full-suite runs;
    pythonfmu's own tracker reports heap corruption after use from fmpy). A forked child keeps the
    test's process clean: fixtures are set up in the parent, the test body runs in the child, and a
    failure there (its traceback) or the child's death fails the test.
    """
    if pyfuncitem.get_closest_marker("isolated") is None or not hasattr(os, "fork"):
        return None
    args = {name: pyfuncitem.funcargs[name] for name in pyfuncitem._fixtureinfo.argnames}
    read_end, write_end = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: run the test, report, and leave without running any parent cleanup
        os.close(read_end)
        status = 0
        try:
            pyfuncitem.obj(**args)
            message = b""
        except BaseException:  # noqa: BLE001 - every failure goes back to the parent
            message = traceback.format_exc().encode() or b"failed"
            status = 1
        with os.fdopen(write_end, "wb") as out:
            out.write(message)
        os._exit(status)
    os.close(write_end)
    with os.fdopen(read_end, "rb") as inp:
        message = inp.read()
    _, wait_status = os.waitpid(pid, 0)
    if message:
        pytest.fail("in the isolated child process:\n" + message.decode(errors="replace"), pytrace=False)
    if wait_status != 0:
        pytest.fail(f"the isolated child process ended abnormally (wait status {wait_status})", pytrace=False)
    return True
