# Seconds-scale evaluation on the tiny table (tests): geometric methods and floors on
# the tiny test and OOD splits.  Add a learned model with
#   fliptosee evaluate --config configs/eval_tiny.yaml --checkpoint runs/tiny_vmf/model.pt
name: tiny
sets:
  - {name: id, table: data/tiny, split: test}
  - {name: ood, table: data/tiny, split: ood}
methods:
  - {name: chsa}
  - {name: bbf}
  - {name: rpf}
  - {name: flip}
  - {name: random}
workers: 1
cache_dir: cache/verify
results_dir: cache/eval_tiny   # outside git (gitignored cache/)
seed: 0
