# SPDX-License-Identifier: MIT
"""The studies: the simulators of the paper's robots (the KUKA iiwa, the FEM soft rod), every
reproduction of the paper's figures and tables (:mod:`~lagrangian_gp.studies.registry`, behind
``lgp reproduce``) and the demo (``lgp demo``). Each reproduction writes DIR/NAME.json, PNGs
and DIR/NAME.npz. The library never imports this package; it imports the library."""
