"""wmr_exp: robust optimal trajectory tracking of a non-holonomic wheeled mobile robot."""

__version__ = "0.1.0"
