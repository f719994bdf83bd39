# Binary traversability over SemanticKITTI raw class ids (the low 16 bits of a .label entry).
# tenext's own table (the released TE-NeXt trained on pre-binarised files): ground classes are
# traversable, unlabeled / outlier are ignored, everything else (including 52 other-structure and
# 99 other-object, which SemanticKITTI's learning_map ignores) is not traversable.
name: semantickitti
traversable: [40, 44, 48, 49, 60, 72]   # road, parking, sidewalk, other-ground, lane-marking, terrain
ignore: [0, 1]                          # unlabeled, outlier
default: non_traversable
