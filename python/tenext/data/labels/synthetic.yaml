# Classes of the procedural simulator (tenext.data.synthetic.CLASSES).
name: synthetic
traversable: [1, 2, 3, 4, 5]      # asphalt, dirt, grass (<= 0.4 m), mud, puddle
ignore: [0]                       # unlabeled
default: non_traversable
