# The runs the report's claims section needs, with three seeds so that each comparison can hold
# or fail: the DGLSS baseline at 0, 10 and 50% symmetric noise (Table I's trend; the baseline
# of Table II), and NPN, DISC, TCL and DuNe at 10% and 50% (Table II). DuNe's branch follows the
# paper's rule: strong up to 20% noise, weak above. 33 runs: 38 minutes on the 2-core box with
# the release build and two local trainers (BENCHMARKS.md, "The claims sweep").
name: claims
profile: small
source: synthetic-kitti
targets: [synthetic-kitti, synthetic-nuscenes, synthetic-poss]
axes:
  - cases:
      - {method: dglss, noise.ratio: 0.0}
      - {method: dglss, noise.ratio: 0.1}
      - {method: dglss, noise.ratio: 0.5}
      - {method: npn, noise.ratio: 0.1}
      - {method: npn, noise.ratio: 0.5}
      - {method: disc, noise.ratio: 0.1}
      - {method: disc, noise.ratio: 0.5}
      - {method: tcl, noise.ratio: 0.1}
      - {method: tcl, noise.ratio: 0.5}
      - {method: dune, noise.ratio: 0.1}
      - {method: dune, noise.ratio: 0.5}
overrides:
  - when: {method: dune, noise.ratio: {le: 0.2}}
    set: {branch: strong}
  - when: {method: dune, noise.ratio: {ge: 0.5}}
    set: {branch: weak}
seeds: [0, 1, 2]
report: {layout: table2}
