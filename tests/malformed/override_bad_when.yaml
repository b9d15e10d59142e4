name: bad
profile: smoke
source: synthetic-kitti
targets: [synthetic-kitti]
overrides:
  - when: {method: {approx: dune}}
    set: {branch: strong}
  - when: {noise.ratio: {lt: fast}}
    set: {branch: weak}
  - set: {branch: weak}
  - when: {nosie.ratio: 0.1}
    set: {branch: weak}
