"""Test-session settings: deterministic CPU XLA, persistent compilation cache."""

import os

os.environ.setdefault("XLA_FLAGS", "--xla_cpu_enable_concurrency_optimized_scheduler=false")
os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402

_cache = os.environ.get("MBOIL_JAX_TEST_CACHE", os.path.join(os.path.expanduser("~"), ".cache", "mboil_jax", "jax_test_cache"))
jax.config.update("jax_compilation_cache_dir", _cache)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
