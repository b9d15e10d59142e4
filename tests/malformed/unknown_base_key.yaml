name: bad
profile: smoke
source: synthetic-kitti
targets: [synthetic-kitti]
base:
  noise.ratoi: 0.1
  optimizer: {lr: 0.01, mommentum: 0.9}
