"""Visibility: what each configuration sees.

Ray casting behind one interface (:mod:`.raycast`: Embree or numpy); the visibility
matrices and their public API (:mod:`.engine`: compute_visibility, VisibilityEngine),
built from the per-target tests (:mod:`.targets`: range, head limits, incidence of feature
points), the tooling-sphere tests (:mod:`.spheres`) and the ray batches cast into the
scenes (:mod:`.batches`); the analytic (z, θ) windows of the cheap tests
(:mod:`.windows`), and mesh decimation for drawings (:mod:`.decimate`).

May import: :mod:`lrplan.model` and below (:mod:`lrplan.files`, :mod:`lrplan.errors`,
:mod:`lrplan.arrays`).
"""
