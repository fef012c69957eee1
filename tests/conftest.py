import os

from jfdi import cpu_flags

# Before JAX starts: the loop compiled the way the CLI compiles it (one device in-process).
os.environ["XLA_FLAGS"] = cpu_flags(devices=1)

import jax  # noqa: E402
from hypothesis import HealthCheck, settings  # noqa: E402

jax.config.update("jax_enable_x64", True)

# Modest example counts: the whole suite runs on a 2-core CPU. HYPOTHESIS_PROFILE=thorough for a
# longer search.
settings.register_profile(
    "jfdi",
    max_examples=40,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.register_profile(
    "thorough",
    max_examples=1000,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "jfdi"))
