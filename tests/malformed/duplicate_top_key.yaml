name: bad
profile: smoke
source: synthetic-kitti
targets: [synthetic-kitti]
seeds: [0]
profile: small
seeds: [1]
