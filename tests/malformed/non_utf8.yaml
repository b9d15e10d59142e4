name: café
profile: smoke
