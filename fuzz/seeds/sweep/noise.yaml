# Table I of the paper: the DGLSS baseline under growing symmetric label noise (0% to 50%),
# trained on the KITTI-like domain, evaluated on all three.
# For the real datasets, replace the domains, e.g.
#   source: {dataset: semantickitti, path: /data/semantickitti}
#   targets: [{dataset: semantickitti, path: /data/semantickitti}, {dataset: nuscenes, path: /data/nuscenes}, {dataset: semanticposs, path: /data/semanticposs}]
# and use `profile: paper` on GPU nodes.
name: noise
profile: small
source: synthetic-kitti
targets: [synthetic-kitti, synthetic-nuscenes, synthetic-poss]
base:
  method: dglss
axes:
  - product:
      noise.ratio: [0.0, 0.02, 0.05, 0.1, 0.2, 0.5]
seeds: [0]
report: {layout: table1}
