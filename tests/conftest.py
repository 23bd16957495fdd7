"""Suite-wide JAX flags: float64, strict rank and dtype promotion, and two CPU devices so that every
sharded path runs on more than one device (tests on float32 or on one device say so explicitly).

Strict dtype promotion makes an implicit mix of dtypes (a float32 array meeting a float64 one, an
int array meeting a float one) an error instead of a silent upcast: the float32 runs must stay
float32 all the way through.

One persistent compilation cache serves the whole session, in a temporary folder removed at the
end: the suite is compile-bound, and each module's programs are dropped after it (below), so a
later module that compiles the same program reads it back instead of compiling it again. The
commands the tests run in this process, and the processes they start, use the same folder
(`OMNIJAX_COMPILE_CACHE`), never the user's ~/.cache. The tests of the cache itself
(`tests/test_compile_cache.py`) and of recompilation give their processes folders of their own and
count their own compilations.
"""

import gc
import os
import shutil
import tempfile

import pytest

# The young generation collected every 20,000 net allocations instead of 700: tracing allocates
# millions of short-lived objects, and in a worker that holds hundreds of traced programs each
# automatic collection that reaches the old generation walks all of them (the whole suite's
# workers: 129 s at 700, 54 s at 20,000; docs/testing.md).
gc.set_threshold(20_000, 10, 10)

# The pytest process that starts the session makes the folder; its pytest-xdist workers inherit it
# through the environment, so that a program one worker compiled the other reads back, and only
# the process that made it removes it.
_OWNER = "OMNIJAX_TEST_SESSION_CACHE" not in os.environ
if _OWNER:
    os.environ["OMNIJAX_TEST_SESSION_CACHE"] = tempfile.mkdtemp(prefix="omnijax-test-compile-cache-")
SESSION_CACHE = os.environ["OMNIJAX_TEST_SESSION_CACHE"]
os.environ["OMNIJAX_COMPILE_CACHE"] = SESSION_CACHE

if "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2").strip()

from tuning import xla  # noqa: E402 - after XLA_FLAGS: it adds to them

xla.enable_multi_output_fusion()  # the command line's XLA options: the suite tests its programs

import jax  # noqa: E402 - after XLA_FLAGS

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")
jax.config.update("jax_numpy_dtype_promotion", "strict")

from tuning import compile_cache  # noqa: E402 - after the flags

compile_cache.configure(SESSION_CACHE)  # every program, however fast it compiled


def pytest_sessionfinish(session, exitstatus):
    if _OWNER:
        shutil.rmtree(SESSION_CACHE, ignore_errors=True)


MAPPINGS_BEFORE_CLEARING = 30_000  # of the kernel's 65,530 per process (vm.max_map_count)


def _mappings() -> int:
    """The memory mappings this process holds (Linux); where that cannot be read, a count that
    clears the caches after every module."""
    try:
        with open("/proc/self/maps", "rb") as f:
            return sum(1 for _ in f)
    except OSError:
        return MAPPINGS_BEFORE_CLEARING + 1


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    """Drop every compiled program after a test module once the process holds more than
    MAPPINGS_BEFORE_CLEARING memory mappings. Each XLA:CPU executable holds mappings; the suite
    compiles hundreds of programs, and kept alive by the jit caches they exceeded the kernel's
    limit on mappings per process (vm.max_map_count, 65530) and crashed the run in XLA's compiler
    (a segmentation fault) two thirds of the way through. Below the threshold the programs stay
    compiled, so that the next module that calls the same function neither traces nor compiles it
    again; past it, the session's persistent cache gives them back without compiling them again."""
    yield
    if _mappings() > MAPPINGS_BEFORE_CLEARING:
        jax.clear_caches()
