"""The simulated world below the stages: the car and the other road users stepped in simulated time (`world.py`),
its settings (`config.py`), and the one drive loop (`drive.py`) that `fcp sim` and the bridge's sim backend both run."""
