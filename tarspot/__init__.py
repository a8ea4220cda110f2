"""tarspot: offline crop-survey analysis of UAV video and flight logs (tar spot in maize)."""

__version__ = "0.1.0"

__all__ = ["__version__"]
