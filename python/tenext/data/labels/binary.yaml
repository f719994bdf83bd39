# tenext's own .label output: 1 = traversable, 0 = not, 0xFFFF = not classified (ignored).
name: binary
traversable: [1]
ignore: [65535]
default: non_traversable
