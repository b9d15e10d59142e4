name: [bad]
profile: 3
source: {dataset: semantickitti, path: 7}
targets: synthetic-kitti
