# Seconds-scale dataset for tests and notebooks: a few shapes, few drops.
name: tiny
kind: blocks
seed: 0
out_dir: data/tiny
id_counts: {7: 4, 8: 3, 9: 3}
ood_counts: {10: 2}
split_fractions: [0.5, 0.25, 0.25]
n_drops: 40
tilts_deg: [5.0, 10.0]
n_tilt_dirs: 2
workers: 2
