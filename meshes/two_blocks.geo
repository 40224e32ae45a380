// Two blocks, one above the other with a 5 mm gap: lower [0, 0.2]^2 x [0, 0.1] m, upper
// [0.02, 0.18] x [0.03, 0.17] x [0.105, 0.205] m. Volume groups lower and upper; facet group
// bottom (z = 0). Mesh: [mesh] file = "meshes/two_blocks.geo" with resolution = h.
SetFactory("OpenCASCADE");
Box(1) = {0, 0, 0, 0.2, 0.2, 0.1};
Box(2) = {0.02, 0.03, 0.105, 0.16, 0.14, 0.1};
e = 1e-6;
Physical Surface("bottom") = Surface In BoundingBox {-e, -e, -e, 0.2 + e, 0.2 + e, e};
Physical Volume("lower") = {1};
Physical Volume("upper") = {2};
