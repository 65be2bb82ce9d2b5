import jax

# Tests run in float64 throughout (the references too).
jax.config.update("jax_enable_x64", True)
