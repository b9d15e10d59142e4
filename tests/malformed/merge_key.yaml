name: bad
profile: smoke
source: synthetic-kitti
targets: [synthetic-kitti]
defaults: &d {method: dune, branch: sideways}
base:
  <<: *d
  steps: 10
