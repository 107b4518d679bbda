// sat_rd.vert: full-screen triangle for the recursive-doubling passes (sat_rd.frag).
// Host: satbake/backends/gl.py (GLBackend, "rd").
// Bindings: none (no vertex buffers: gl_VertexID 0, 1, 2 give a triangle covering the viewport).
// Dispatch geometry: glDrawArrays(GL_TRIANGLES, 0, 3) with an empty vertex array object, viewport
//   M x M, so the fragment shader runs once per texel centre.
// Precision: clip-space positions are exactly -1, 1 and 3; no data passes through here.

#version 430

void main() {
    vec2 p = vec2(float((gl_VertexID << 1) & 2), float(gl_VertexID & 2));
    gl_Position = vec4(p * 2.0 - 1.0, 0.0, 1.0);
}
