"""Suite-wide JAX flags: float64, strict rank and dtype promotion, and two CPU devices so that every
sharded path runs on more than one device (tests on float32 or on one device say so explicitly).

Strict dtype promotion makes an implicit mix of dtypes (a float32 array meeting a float64 one, an
int array meeting a float one) an error instead of a silent upcast: the float32 runs must stay
float32 all the way through.
"""

import os

import pytest

# The command line's persistent compilation cache (`tuning.compile_cache`) stays off for the commands
# the tests run in this process: they must not write into the user's ~/.cache. The tests of the
# cache give their processes a folder of their own.
os.environ.setdefault("OMNIJAX_COMPILE_CACHE", "off")

if "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2").strip()

from tuning import xla  # after XLA_FLAGS: it adds to them

xla.enable_multi_output_fusion()  # the command line's XLA options: the suite tests its programs

import jax  # noqa: E402 - after XLA_FLAGS

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")
jax.config.update("jax_numpy_dtype_promotion", "strict")


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    """Drop every compiled program after each test module. Each XLA:CPU executable holds memory
    mappings; the suite compiles hundreds of programs, and kept alive by the jit caches they
    exceeded the kernel's limit on mappings per process (vm.max_map_count, 65530) and crashed the
    run in XLA's compiler (a segmentation fault) two thirds of the way through."""
    yield
    jax.clear_caches()
