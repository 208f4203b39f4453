"""mint_jax: MINT (Mimic Intent, Not Just Trajectories) in JAX/Flax.

Subpackages are imported lazily by their users; importing `mint_jax` itself pulls in neither
TensorFlow nor JAX.
"""

__version__ = "0.1.0"
