// A quarter of a slab for indentation (Hertz): [0, 1] x [0, 1] x [-1, 0] m, graded from
// 0.005 m at the origin of the top face (where a sphere presses) to 0.15 m far from it.
// Groups: xmin, ymin (symmetry planes), zmin (clamped), zmax (the top, contact), xmax, ymax,
// body. Without [mesh] resolution the grading below is used; a resolution makes it uniform.
SetFactory("OpenCASCADE");
L = 1.0;
Box(1) = {0, 0, -L, L, L, L};
e = 1e-6;
Physical Surface("xmin") = Surface In BoundingBox {-e, -e, -L - e, e, L + e, e};
Physical Surface("xmax") = Surface In BoundingBox {L - e, -e, -L - e, L + e, L + e, e};
Physical Surface("ymin") = Surface In BoundingBox {-e, -e, -L - e, L + e, e, e};
Physical Surface("ymax") = Surface In BoundingBox {-e, L - e, -L - e, L + e, L + e, e};
Physical Surface("zmin") = Surface In BoundingBox {-e, -e, -L - e, L + e, L + e, -L + e};
Physical Surface("zmax") = Surface In BoundingBox {-e, -e, -e, L + e, L + e, e};
Physical Volume("body") = {1};
Point(100) = {0, 0, 0};
Field[1] = Distance;
Field[1].PointsList = {100};
Field[2] = Threshold;
Field[2].InField = 1;
Field[2].SizeMin = 0.005;
Field[2].SizeMax = 0.15;
Field[2].DistMin = 0.06;
Field[2].DistMax = 0.6;
Background Field = 2;
Mesh.MeshSizeExtendFromBoundary = 0;
Mesh.MeshSizeFromPoints = 0;
Mesh.MeshSizeFromCurvature = 0;
