# A cell for a NIST test part (used by tests/test_import_step.py): radar 1.5 m from the
# table axis, six tooling spheres on the fixture; the part comes from the STEP file.
name: nist-part cell
units: mm
turntable: {axis_point_mm: [0, 0, 0], axis_direction: [0, 0, 1], theta_range_deg: [-180, 180], speed_deg_s: 10}
track: {origin_mm: [1500, 0, 0], direction: [0, 0, 1], z_range_mm: [0, 3000], speed_mm_s: 100}
sensor: {range_mm: [300, 8000], elevation_deg: [-75, 75], time_per_sphere_s: 6, time_per_point_s: 0.5}
n_s: 3
sampling: {z_step_mm: 250, theta_step_deg: 15}
spheres:
  - {name: TS1, center_mm: [600, 0, 40], radius_mm: 19.05}
  - {name: TS2, center_mm: [300, 520, 60], radius_mm: 19.05}
  - {name: TS3, center_mm: [-300, 520, 80], radius_mm: 19.05}
  - {name: TS4, center_mm: [-600, 0, 40], radius_mm: 19.05}
  - {name: TS5, center_mm: [-300, -520, 60], radius_mm: 19.05}
  - {name: TS6, center_mm: [300, -520, 80], radius_mm: 19.05}
