name: bad
profile: smoke
source: synthetic-kitti
targets: [synthetic-kitti]
base:
  steps: twenty
  batch: 1.5
  polarmix: maybe
