name: bad
profile: smoke
source: synthetic-kitti
targets: [synthetic-kitti]
# Two cases may share a label (their runs differ); one case may not name two.
axes:
  - cases:
      - {label: row, method: dglss, label: again}
      - {label: row, method: dglss, noise.ratio: 0.1}
