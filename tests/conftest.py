"""Test-session settings: deterministic CPU XLA, persistent compilation cache."""

import os

os.environ.setdefault("XLA_FLAGS", "--xla_cpu_enable_concurrency_optimized_scheduler=false")
os.environ.setdefault("JAX_PLATFORMS", "cpu")

_cache = os.environ.get("MBOIL_JAX_TEST_CACHE", os.path.join(os.path.expanduser("~"), ".cache", "mboil_jax", "jax_test_cache"))
# set in the environment, so the tests' subprocesses (the CLI runs) share the cache
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", _cache)
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "1")

import jax  # noqa: E402

jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
jax.config.update("jax_persistent_cache_min_compile_time_secs", float(os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"]))
