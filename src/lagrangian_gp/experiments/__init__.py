# SPDX-License-Identifier: MIT
"""Reproductions of the paper's experiments; each writes DIR/NAME.json, PNGs and DIR/NAME.npz."""
