// Cook's membrane (Cook 1974): the tapered panel with corners (0, 0), (48, 44), (48, 60) and
// (0, 44) mm, extruded 10 mm in z. Groups: clamped (the face x = 0), loaded (the face
// x = 48 mm, where the shear traction acts), front and back (z = 0 and z = 10 mm), body.
SetFactory("OpenCASCADE");
t = 0.010;
Point(1) = {0.000, 0.000, 0};
Point(2) = {0.048, 0.044, 0};
Point(3) = {0.048, 0.060, 0};
Point(4) = {0.000, 0.044, 0};
Line(1) = {1, 2};
Line(2) = {2, 3};
Line(3) = {3, 4};
Line(4) = {4, 1};
Curve Loop(1) = {1, 2, 3, 4};
Plane Surface(1) = {1};
Extrude {0, 0, t} { Surface{1}; }
e = 1e-6;
Physical Surface("clamped") = Surface In BoundingBox {-e, -e, -e, e, 0.044 + e, t + e};
Physical Surface("loaded") = Surface In BoundingBox {0.048 - e, 0.044 - e, -e, 0.048 + e, 0.060 + e, t + e};
Physical Surface("back") = Surface In BoundingBox {-e, -e, -e, 0.048 + e, 0.060 + e, e};
Physical Surface("front") = Surface In BoundingBox {-e, -e, t - e, 0.048 + e, 0.060 + e, t + e};
Physical Volume("body") = Volume{:};
