"""The tiny study runs the tests share: the smoke presets, smaller still.

One update period per phase keeps the gradient path in every phase at little cost.
"""

HOVERSHIP = [
    "--preset", "smoke", "--seeds", "2", "--set", "all.total_steps=300", "--set",
    "all.hidden=(16,16)", "--set", "all.update_after=250", "--set", "task.start_steps=100",
    "--eval-every", "100", "--eval-steps", "20", "--test-len", "20", "--no-progress",
]  # fmt: skip

CARTPOLE = [
    "--preset", "smoke", "--seeds", "2", "--set", "all.total_steps=300", "--set",
    "all.hidden=(16,16)", "--set", "all.update_after=100", "--set", "lss.start_steps=300",
    "--set", "tlss.start_steps=0", "--set", "sacpa.start_steps=100", "--eval-every", "100",
    "--eval-steps", "50", "--test-len", "50", "--no-progress",
]  # fmt: skip
# The cart-pole run the tests share sweeps the task's γ, one value per seed.
CARTPOLE_GAMMAS = (0.9, 0.5)
