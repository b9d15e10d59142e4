name: bad
profile: smoke
source: synthetic-kitti
targets: [synthetic-kitti]
seeds: [4, 4]
