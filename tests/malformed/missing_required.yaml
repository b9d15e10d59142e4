profile: smoke
axes:
  - cases:
      - {label: only}
