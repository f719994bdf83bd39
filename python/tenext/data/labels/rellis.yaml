# Binary traversability over RELLIS-3D ontology ids (os1_cloud_node_semantickitti_label_id files).
# Traversable: dirt, grass, asphalt, concrete, puddle, mud. Ignored: void (including the Ouster's
# (0,0,0) no-returns), sky. Everything else (tree, pole, water, vehicle, object, building, log,
# person, fence, bush, barrier, rubble) is not traversable.
name: rellis
traversable: [1, 3, 10, 23, 31, 33]
ignore: [0, 7]
default: non_traversable
