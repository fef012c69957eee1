# Importing any JAX-using part of jfdi enables float64: energy residuals integrate power over
# 10⁴ samples, and the method's correctness is stated in float64 (studies may opt into float32).
import jax

jax.config.update("jax_enable_x64", True)
