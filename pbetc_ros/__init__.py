"""pbetc_ros: plant, trigger and monitor as ROS 2 nodes (see issue: ROS nodes)."""
from pathlib import Path

CONFIG_DIR = Path(__file__).parent / "config"
PAPER_EXAMPLE_YAML = CONFIG_DIR / "paper_example.yaml"
