// Two blocks 2 mm apart: lower [0, 0.2]^2 x [0, 0.1] m, upper [0.02, 0.18] x [0.03, 0.17] x
// [0.102, 0.202] m. Facet groups bottom (z = 0) and top (the lower block's top, z = 0.1);
// volume groups lower and upper. The step-start test prescribes the top, the contact face.
SetFactory("OpenCASCADE");
Box(1) = {0, 0, 0, 0.2, 0.2, 0.1};
Box(2) = {0.02, 0.03, 0.102, 0.16, 0.14, 0.1};
e = 1e-6;
Physical Surface("bottom") = Surface In BoundingBox {-e, -e, -e, 0.2 + e, 0.2 + e, e};
Physical Surface("top") = Surface In BoundingBox {-e, -e, 0.1 - e, 0.2 + e, 0.2 + e, 0.1 + e};
Physical Volume("lower") = {1};
Physical Volume("upper") = {2};
