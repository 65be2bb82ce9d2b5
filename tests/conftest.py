import os

# jtotp's programs are compiled per process in the suite, not kept on disk: tests must not depend on (or fill)
# the user's cache. test_process.py checks the disk cache in processes of its own.
os.environ["JTOTP_CACHE_DIR"] = "off"

import jax  # noqa: E402

# Tests run in float64 throughout (the references too).
jax.config.update("jax_enable_x64", True)

from hypothesis import HealthCheck, settings  # noqa: E402

# CI runs a small number of examples; the nightly run (README) sets HYPOTHESIS_PROFILE=nightly.
settings.register_profile("ci", max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("nightly", max_examples=2000, deadline=None, suppress_health_check=list(HealthCheck))
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))
