name: bad
profile: smoke
source: synthetic-kiti
targets: [synthetic-kitti, {dataset: waymo}]
