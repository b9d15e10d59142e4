name: bad
profile: smoke
source: synthetic-kitti
targets: [synthetic-kitti]
report: {layout: table4, columns: [label, polarmixx, runtime]}
