# Seconds-scale training on the tiny table (tests and notebooks): a small encoder on 256 points.
name: tiny_vmf
data: data/tiny
out_dir: runs
method: vmf
width: 0.25
n_points: 256
npoint: [64, 16]
nsample: [16, 8]
train_views: 4
batch_size: 8
max_epochs: 3
head_epochs: 2
workers: 1
