# Table IV of the paper: the ablation. Rows 1-4 switch PolarMix and NPN on the DGLSS baseline at
# 10% noise; rows 5-7 are DuNe with its consistency branch flipped against the default rule (at
# 50%, 20%, 10% noise); row 8 is DuNe at 10% with the default (strong) branch. The default rule
# is the pair of overrides; a row that names its branch keeps it, because axis values win.
# For the real datasets, replace the domains, e.g.
#   source: {dataset: semantickitti, path: /data/semantickitti}
#   targets: [{dataset: semantickitti, path: /data/semantickitti}, {dataset: nuscenes, path: /data/nuscenes}, {dataset: semanticposs, path: /data/semanticposs}]
# and use `profile: paper` on GPU nodes.
name: ablation
profile: small
source: synthetic-kitti
targets: [synthetic-kitti, synthetic-nuscenes, synthetic-poss]
base:
  method: dune
  noise: {kind: symmetric}
axes:
  - cases:
      - {label: "10% DGLSS", method: dglss, polarmix: false, npn: false, noise.ratio: 0.1}
      - {label: "10% DGLSS + PolarMix", method: dglss, polarmix: true, npn: false, noise.ratio: 0.1}
      - {label: "10% DGLSS + NPN", method: dglss, polarmix: false, npn: true, noise.ratio: 0.1}
      - {label: "10% DGLSS + NPN + PolarMix", method: dglss, polarmix: true, npn: true, noise.ratio: 0.1}
      - {label: "50% Noise strong branch", noise.ratio: 0.5, branch: strong}
      - {label: "20% Noise weak branch", noise.ratio: 0.2, branch: weak}
      - {label: "10% Noise weak branch", noise.ratio: 0.1, branch: weak}
      - {label: "10% DuNe", noise.ratio: 0.1}
overrides:
  - when: {method: dune, noise.ratio: {le: 0.2}}
    set: {branch: strong}
  - when: {method: dune, noise.ratio: {ge: 0.5}}
    set: {branch: weak}
# Three seeds, so that every number in the report has its spread and the claims section can
# separate rows (`--set seeds=1` for one quick pass).
seeds: [0, 1, 2]
report: {layout: table4, columns: [label, polarmix, npn, branch]}
