// Two plates 0.2 x 0.2 x 0.004 m, the upper 0.5 mm above the lower: every vertex of the
// facing faces is within the contact distance of the other plate (a resting block's worst
// case for the surface contact). Volume groups lower and upper, facet group bottom (z = 0).
// For studies/surface_contact.py: [mesh] file = "meshes/two_plates.geo", resolution = h.
SetFactory("OpenCASCADE");
t = 0.004; gap = 0.0005;
Box(1) = {0, 0, 0, 0.2, 0.2, t};
Box(2) = {0, 0, t + gap, 0.2, 0.2, t};
e = 1e-6;
Physical Surface("bottom") = Surface In BoundingBox {-e, -e, -e, 0.2 + e, 0.2 + e, e};
Physical Volume("lower") = {1};
Physical Volume("upper") = {2};
