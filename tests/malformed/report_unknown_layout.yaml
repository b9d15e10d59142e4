name: bad
profile: smoke
source: synthetic-kitti
targets: [synthetic-kitti]
report: {layout: table5}
