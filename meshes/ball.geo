// A ball of radius 0.1 m resting on z = 0 (centre (0, 0, 0.1)). Groups: surface, body.
SetFactory("OpenCASCADE");
R = 0.1;
Sphere(1) = {0, 0, R, R};
Physical Surface("surface") = Surface{:};
Physical Volume("body") = {1};
