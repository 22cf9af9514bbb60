"""segtopo: epithelial tissue topology from microscopy images and models."""

__version__ = "0.1.0"

__all__ = ["__version__"]
