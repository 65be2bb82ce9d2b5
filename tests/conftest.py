import jax

# Tests run in float64 throughout (the references too).
jax.config.update("jax_enable_x64", True)

import os

from hypothesis import HealthCheck, settings

# CI runs a small number of examples; the nightly run (README) sets HYPOTHESIS_PROFILE=nightly.
settings.register_profile("ci", max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("nightly", max_examples=2000, deadline=None, suppress_health_check=list(HealthCheck))
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))
