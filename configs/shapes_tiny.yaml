# Seconds-scale shapes dataset for tests and notebooks: 12 objects, few drops and tilts.
# 0.5/0.5 because the split is per family: the three families with two objects give one
# val object each (a one-object family is all train).
name: shapes_tiny
kind: shapes
seed: 0
out_dir: data/shapes_tiny
shape_counts: {box: 2, cylinder: 1, cone: 1, revolved: 2, extrusion: 1, superquadric: 1, union: 2,
               random_urdf: 1, polycube: 1}
split_fractions: [0.5, 0.5, 0.0]
n_drops: 40
tilts_deg: [5.0, 10.0]
n_tilt_dirs: 2
coplanar_tol_deg: 3.0
workers: 2
