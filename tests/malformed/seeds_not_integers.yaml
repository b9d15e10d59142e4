name: bad
profile: smoke
source: synthetic-kitti
targets: [synthetic-kitti]
seeds: [0, 1.5, two, -3]
