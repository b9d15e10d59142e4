# Table II of the paper: TCL, DISC, NPN and DuNe at 10%, 20% and 50% symmetric label noise.
# DuNe's consistency branch follows the paper's rule: the strong (PolarMix) view's set up to 20%
# noise, the weak view's set at 50% (set by the overrides below).
# For the real datasets, replace the domains, e.g.
#   source: {dataset: semantickitti, path: /data/semantickitti}
#   targets: [{dataset: semantickitti, path: /data/semantickitti}, {dataset: nuscenes, path: /data/nuscenes}, {dataset: semanticposs, path: /data/semanticposs}]
# and use `profile: paper` on GPU nodes.
name: methods
profile: small
source: synthetic-kitti
targets: [synthetic-kitti, synthetic-nuscenes, synthetic-poss]
axes:
  - product:
      noise.ratio: [0.1, 0.2, 0.5]
      method: [tcl, disc, npn, dune]
overrides:
  - when: {method: dune, noise.ratio: {le: 0.2}}
    set: {branch: strong}
  - when: {method: dune, noise.ratio: {ge: 0.5}}
    set: {branch: weak}
seeds: [0]
report: {layout: table2}
