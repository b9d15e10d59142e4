name: bad
profile: smoke
source: synthetic-kitti
targets: [synthetic-kitti]
seed: [0, 1]
reprot: {layout: table1}
