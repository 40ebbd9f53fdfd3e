"""Test-session settings: deterministic CPU XLA, persistent compilation cache."""

import os

os.environ.setdefault("XLA_FLAGS", "--xla_cpu_enable_concurrency_optimized_scheduler=false")
os.environ.setdefault("JAX_PLATFORMS", "cpu")

_cache = os.environ.get("MBOIL_JAX_TEST_CACHE", os.path.join(os.path.expanduser("~"), ".cache", "mboil_jax", "jax_test_cache"))
# set in the environment (JAX reads it at import), so the tests' subprocesses (the CLI runs) share the cache
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", _cache)
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")  # every program: the CLI runs
# compile hundreds of sub-second ones, and the later runs of one configuration then load them all
