"""Transfer of trained policies to other simulators and robots (``robotarium``: the Robotarium)."""
