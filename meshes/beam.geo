// The cantilever beam [0, 1] x [0, 0.1] x [0, 0.1] m with the box generator's groups:
// faces xmin, xmax, ymin, ymax, zmin, zmax and the volume body.
// Mesh: python -m solver run SCENE (with [mesh] file = "meshes/beam.geo", resolution = h),
// or gmsh meshes/beam.geo -3 -clmax h -o beam.msh.
SetFactory("OpenCASCADE");
Lx = 1.0; Ly = 0.1; Lz = 0.1;
Box(1) = {0, 0, 0, Lx, Ly, Lz};
e = 1e-6;
Physical Surface("xmin") = Surface In BoundingBox {-e, -e, -e, e, Ly + e, Lz + e};
Physical Surface("xmax") = Surface In BoundingBox {Lx - e, -e, -e, Lx + e, Ly + e, Lz + e};
Physical Surface("ymin") = Surface In BoundingBox {-e, -e, -e, Lx + e, e, Lz + e};
Physical Surface("ymax") = Surface In BoundingBox {-e, Ly - e, -e, Lx + e, Ly + e, Lz + e};
Physical Surface("zmin") = Surface In BoundingBox {-e, -e, -e, Lx + e, Ly + e, e};
Physical Surface("zmax") = Surface In BoundingBox {-e, -e, Lz - e, Lx + e, Ly + e, Lz + e};
Physical Volume("body") = {1};
