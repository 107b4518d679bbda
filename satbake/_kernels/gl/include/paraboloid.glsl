// paraboloid.glsl: satbake's dual-paraboloid mapping for runtime lookups (docs/conventions.md
// section 3; the same formulas as satbake/paraboloid.py).  Included by gl/runtime/satbake_ibl.glsl.
//
//   world frame: right-handed, +Y up.  Faces: 0 = front (y >= 0), 1 = back (y <= 0).
//   front (s, t) = (x, z) / (1 + y)        back (s, t) = (x, z) / (1 - y)
//   inverse, r2 = s^2 + t^2:  front d = (2s, 1 - r2, 2t) / (1 + r2), back d = (2s, r2 - 1, 2t) / (1 + r2)
//   a face of N texels (+ P padding each side) has texel (column i, row j) centred at
//   s = 2 (i - P + 1/2) / N - 1,  t = 2 (j - P + 1/2) / N - 1;  texelFetch(tex, ivec2(i, j)) reads it.
//
// Precision: float32; (s, t) of a unit vector is off by a few ulps (one add, one divide).

// (s, t) of direction d on the given face (r > 1 for directions of the other hemisphere).
vec2 satbake_face_st(vec3 d, int face) {
    float den = 1.0 + (face == 0 ? d.y : -d.y);
    return vec2(d.x, d.z) / den;
}

// Continuous texel position (column, row) of (s, t): texel centres are the integers.
vec2 satbake_texel_position(vec2 st, float size, float padding) {
    return (st + 1.0) * (0.5 * size) + (padding - 0.5);
}

// Weight of the front face at height y: 1 for y >= eps, 0 for y <= -eps, linear in between.
// Inside the band both faces are read and blended, so lookups are continuous across the rim.
float satbake_front_weight(float y, float eps) {
    return clamp((y + eps) / (2.0 * eps), 0.0, 1.0);
}

// World direction of face coordinates (s, t), valid for every (s, t), padding included.
vec3 satbake_face_dir(int face, vec2 st) {
    float r2 = dot(st, st);
    float y = face == 0 ? 1.0 - r2 : r2 - 1.0;
    return vec3(2.0 * st.x, y, 2.0 * st.y) / (1.0 + r2);
}
