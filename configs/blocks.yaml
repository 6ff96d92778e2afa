# Block ID (7, 8, 9 voxels: 400 each, 70/15/15) and Block OOD (60 ten-voxel shapes).
# n_drops is 300, not the paper's 1000: see BUILD-NOTES.md ("Drops per object").
name: blocks
kind: blocks
seed: 0
out_dir: data/blocks
id_counts: {7: 400, 8: 400, 9: 400}
ood_counts: {10: 60}
n_drops: 300
workers: 2
