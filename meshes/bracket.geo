// A hollow L-bracket, made with OpenCASCADE booleans (a shape the box generator cannot give):
// a base plate 0.10 x 0.04 x 0.01 m and an upright plate 0.01 x 0.04 x 0.08 m joined
// (BooleanUnion), with a bolt hole of radius 8 mm through the base (BooleanDifference).
// Groups: wall (the back face x = 0 of the upright, to clamp), hole (the bolt hole's wall),
// tip (the end face x = 0.10 of the base, to load), body.
SetFactory("OpenCASCADE");
Box(1) = {0, 0, 0, 0.10, 0.04, 0.01};
Box(2) = {0, 0, 0, 0.01, 0.04, 0.08};
Cylinder(3) = {0.07, 0.02, -0.01, 0, 0, 0.03, 0.008};
BooleanUnion(4) = { Volume{1}; Delete; }{ Volume{2}; Delete; };
BooleanDifference(5) = { Volume{4}; Delete; }{ Volume{3}; Delete; };
e = 1e-6;
Physical Surface("wall") = Surface In BoundingBox {-e, -e, -e, e, 0.04 + e, 0.08 + e};
Physical Surface("hole") = Surface In BoundingBox {0.062 - e, 0.012 - e, -e, 0.078 + e, 0.028 + e, 0.01 + e};
Physical Surface("tip") = Surface In BoundingBox {0.10 - e, -e, -e, 0.10 + e, 0.04 + e, 0.01 + e};
Physical Volume("body") = Volume{:};
