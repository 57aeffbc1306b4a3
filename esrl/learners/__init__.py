"""Built-in learners. Importing this module registers them."""
from esrl.learners import fuzzy_vi  # noqa: F401
from esrl.learners import trajopt  # noqa: F401,E402
from esrl.learners import approx  # noqa: F401,E402  (approx_vi, approx_pi: Algorithm 6)
