import os

os.environ.setdefault("MPLBACKEND", "Agg")

# Tests see no shipped datasets (datasets/mujoco) unless a test points IDVE_SHIPPED_DATA somewhere itself.
os.environ["IDVE_SHIPPED_DATA"] = os.path.join(os.path.dirname(__file__), "no-shipped-data")
