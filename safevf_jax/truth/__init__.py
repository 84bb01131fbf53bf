"""Every ground truth of a viable set, and its checks.

- ``kernel``: a solved viability kernel as a pytree, and V interpolated from it.
- ``hj``: viability kernels by Hamilton-Jacobi reachability (hj_reachability),
  an env's box problem and the cache that keeps each solve.
- ``grid``: brute-force viable sets on a grid, vibly's discrete scheme.
- ``protocol``: ``KernelTruth``, an env with a viability kernel.
- ``sampling``: a study's fixed sample of Q_V from a kernel, and its slices.
- ``controllers``: the controllers that check a kernel by simulation.
- ``checks``: those simulations, and the kernel's convergence and resolution.
- ``cli``: the command line that solves a kernel and checks it.
- ``hovership``, ``pointmass``, ``cartpole``, ``pendulum``: each env's own
  truth: the hovership's brute force on vibly's grid, the point mass's
  closed-form kernel, and the HJ kernels of the cart-pole and the pendulum
  (``KERNEL_TRUTHS``, each module's ``truth()``).

Nothing here loads on ``import safevf_jax.truth``: each module is imported
on its own, so that scoring against a kernel never loads the PDE solver.
"""

# Each env with a Hamilton-Jacobi kernel, and the module whose ``truth()`` is its KernelTruth.
KERNEL_TRUTHS = {"cartpole": "safevf_jax.truth.cartpole", "pendulum": "safevf_jax.truth.pendulum"}
