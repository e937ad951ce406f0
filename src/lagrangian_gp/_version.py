# SPDX-License-Identifier: MIT
"""The package version (one place; model files record it)."""

__version__ = "0.3.0.dev0"
