// Two balls of radius 0.05 m centred at (-0.06, 0, 0) and (0.06, 0, 0) m: a 2 cm gap.
// Volume groups left and right. Mesh: [mesh] file = "meshes/two_balls.geo", resolution = h.
SetFactory("OpenCASCADE");
Sphere(1) = {-0.06, 0, 0, 0.05};
Sphere(2) = {0.06, 0, 0, 0.05};
Physical Volume("left") = {1};
Physical Volume("right") = {2};
