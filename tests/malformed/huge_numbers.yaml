name: bad
profile: smoke
source: synthetic-kitti
targets: [synthetic-kitti]
base:
  steps: 99999999999999999999999999
  optimizer.lr: 1e400
  batch: 18446744073709551616
seeds: 9223372036854775808
