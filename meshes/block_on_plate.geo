// A block 0.1 x 0.1 x 0.05 m lying 2 mm above a plate 0.6 x 0.2 x 0.05 m (volume groups
// block and plate; facet group bottom, z = 0, to clamp the plate). For friction between
// bodies: [mesh] file = "meshes/block_on_plate.geo" with resolution = h.
SetFactory("OpenCASCADE");
Box(1) = {0, 0, 0, 0.6, 0.2, 0.05};
Box(2) = {0.05, 0.05, 0.052, 0.1, 0.1, 0.05};
e = 1e-6;
Physical Surface("bottom") = Surface In BoundingBox {-e, -e, -e, 0.6 + e, 0.2 + e, e};
Physical Volume("plate") = {1};
Physical Volume("block") = {2};
