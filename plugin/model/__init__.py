"""The cell model: what a cell is, in mm, degrees and seconds.

The cell (:mod:`.cell`: Cell, and every name of the model importable from there), its
parts (:mod:`.parts`: machine, features, spheres, meshes, options), a feature's nominal
geometry (:mod:`.shapes`), the requirements on features (:mod:`.requirements`), the checks
of a cell (:mod:`.validation`: validate_cell), the instrument's noise model
(:mod:`.instrument`), the (z, θ) grid, frames and the cell's motion (:mod:`.kinematics`),
mesh helpers (:mod:`.geometry`) and the points derived from a feature's nominal
(:mod:`.nominals`).

May import: :mod:`lrplan.errors`, :mod:`lrplan.arrays`, :mod:`lrplan.motion`, :mod:`lrplan.files`.
"""
