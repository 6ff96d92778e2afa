# Shapes: ~1 500 household-like training objects beyond polycubes (issue 39 §1), same
# ground-truth protocol as data/blocks (300 drops, 10 deg modes, 16-tilt robustness).
# Families and their parameters: fliptosee/geometry/shapes.py.  Split by object within each
# family, 85/15 train/val (no test split: evaluation is Blocks test/OOD and YCB, zero-shot).
# random_urdf needs pybullet_data (pip install pybullet; in the [test] extra).
# Curved surfaces are tessellated: their near-coplanar triangles merge into faces at 3 deg, as
# the YCB scans' do (at 1 deg a superquadric drop mode matched no analytic face).
name: shapes
kind: shapes
seed: 0
out_dir: data/shapes
shape_counts:
  box: 150
  plate: 60
  disc: 60
  cylinder: 120
  cone: 90
  revolved: 180       # cups, bottles, bowls: closed shells, some partly filled
  extrusion: 120      # L, T, U sections
  superquadric: 120   # cut flat at the bottom (a smooth solid has no stable face)
  union: 240          # mug, hammer, screwdriver, dumbbell, pan, lamp; denser parts
  random_urdf: 260    # pybullet_data/random_urdfs (V-HACD blobs)
  polycube: 100       # 4-6 voxels: disjoint from Blocks (7-10)
split_fractions: [0.85, 0.15, 0.0]
n_drops: 300
coplanar_tol_deg: 3.0
workers: 2
