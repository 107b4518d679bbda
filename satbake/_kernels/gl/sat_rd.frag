// sat_rd.frag: one pass of the paper's recursive doubling (Hensley et al. 2005), the faithful
// float32 baseline of the "paper" encoding.  Host: satbake/backends/gl.py (GLBackend, "rd").
//
// The table is an RGBA32F texture of M x M texels (row j of the face = texel row y = j; unused
// channels are zero).  Each pass renders a full-screen triangle (sat_rd.vert) into the other
// texture of a ping-pong pair:
//   RD_OFFSET = 1:  P_0(x, y) = F(x, y) - offset                  (once per build)
//   RD_OFFSET = 0:  P_i(x, y) = P_{i-1}(x, y) + P_{i-1}((x, y) - u_step),  u_step = (2^i, 0)
//                   for the horizontal passes i = 0..ceil(log2 M)-1, then (0, 2^i) vertically;
//                   reads at negative coordinates are zero.
// Order n repeats the horizontal and vertical phases n times (2 n ceil(log2 M) passes).
//
// Bindings: texture unit 0 = u_source (RGBA32F, texelFetch only: no filtering, no sampler
//   state).  Uniforms: u_step (ivec2), u_offset (vec4, the float32 face mean; RD_OFFSET only).
// Dispatch geometry: one fragment per texel, viewport M x M.
// Precision: float32, one rounding per pass per texel (log-depth association: each term passes
//   through at most 2 n ceil(log2 M) additions); `precise` keeps the compiler from fusing.

#version 430

uniform sampler2D u_source;
uniform ivec2 u_step;
#if RD_OFFSET
uniform vec4 u_offset;
#endif

layout(location = 0) out vec4 out_value;

void main() {
    const ivec2 p = ivec2(gl_FragCoord.xy);
    precise vec4 value = texelFetch(u_source, p, 0);
#if RD_OFFSET
    value = value - u_offset;
#else
    const ivec2 q = p - u_step;
    if (q.x >= 0 && q.y >= 0) value = value + texelFetch(u_source, q, 0);
#endif
    out_value = value;
}
