# Seconds per run, for tests: the DGLSS baseline clean and at 10% noise, and DuNe at 10% noise,
# on the smoke profile (tiny model, 20 steps, 8 training scans). Not a table of the paper.
name: smoke
profile: smoke
source: synthetic-kitti
targets: [synthetic-kitti, synthetic-nuscenes, synthetic-poss]
axes:
  - cases:
      - {label: "clean DGLSS", method: dglss, noise.ratio: 0.0}
      - {label: "10% DGLSS", method: dglss, noise.ratio: 0.1}
      - {label: "10% DuNe", method: dune, noise.ratio: 0.1}
overrides:
  - when: {method: dune, noise.ratio: {le: 0.2}}
    set: {branch: strong}
seeds: [0]
report: {layout: table2}
