# YCB zero-shot set: every mesh under $FLIPTOSEE_YCB_DIR (or ycb_dir), then the
# two-major-modes filter.  Scanned hulls are merged at 3 deg (1 deg splits flat
# faces of scans into slivers; see BUILD-NOTES.md).
name: ycb
kind: ycb
seed: 0
out_dir: data/ycb
density: 500.0
n_drops: 300
coplanar_tol_deg: 3.0
workers: 2
