name: ../escape
profile: smoke
source: synthetic-kitti
targets: [synthetic-kitti]
