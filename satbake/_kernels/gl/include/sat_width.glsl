// sat_width.glsl: roughness -> SAT kernel width at a lookup, exactly the bake's mapping
// (satbake.chain.component_geometry and satbake.chain.blend_widths, docs/chains.md
// "Per-texel widths"), in rational float32 arithmetic.  Included by gl/runtime/satbake_ibl.glsl.
//
// A mixture component has pole standard deviation sigma and box width w (face s-units).  At face
// radius r0 the circle of angular radius 2 atan(sigma) about the lookup axis is the plane circle
// between r- and r+, r+- = tan(atan(r0) +- atan(sigma)) (the outer edge capped at 0.95 pi / 2 of
// polar angle).  By the tangent addition formula, while uncapped,
//     rho / sigma = (1 + r0^2) / (1 - r0^2 sigma^2),   shift = r0 sigma^2 (1 + r0^2) / (1 - r0^2 sigma^2)
// (rho = (r+ - r-) / 2, shift = (r+ + r-) / 2 - r0): no trigonometry, no cancellation.
// The kernel is w rho / sigma wide and moves outwards by shift (continuously: the bake rounds the
// shift of its output texels to whole texels, a lookup between texels keeps it fractional).
//
// Widths: T texels is blended between integer widths w0 and w0 + 1 with weight frac so that the
// variance matches the continuous kernel's, n T^2 / 12, against the discrete kernel's
// (n (w^2 - 1) + 1) / 12:  w0 = floor(sqrt(T^2 + (n - 1) / n)),  frac = (T^2 + (n-1)/n - w0^2) / (2 w0 + 1).
// Clamped so that w0 + 1 <= max_width (frac = 1 there): continuous in T.
//
// Precision: each quantity is a handful of float32 operations, relative error <= 8 ulp; the
// floor is corrected to the exact integer square root of the float32 value; the result of the
// blend is continuous across integer widths, so a rounding that moves w0 by one changes nothing.

const float SATBAKE_CONE_CAP = 12.706204736174707;  // tan(0.95 pi / 2) = tan(0.475 pi)

// Texel width T and radial shift (texels) of a component (pole sigma and width in s-units) at
// face radius r0 on a face of `size` texels.
void satbake_component_texels(float sigma, float width, float r0, float size,
                              out float texels, out float shift) {
    float q = r0 * sigma;
    float r_minus = (r0 - sigma) / (1.0 + q);
    bool capped = q >= 1.0;
    if (!capped) {
        capped = (r0 + sigma) / (1.0 - q) >= SATBAKE_CONE_CAP;
    }
    float half_size = 0.5 * size;
    if (capped) {
        texels = width * (0.5 * (SATBAKE_CONE_CAP - r_minus) / sigma) * half_size;
        shift = (0.5 * (SATBAKE_CONE_CAP + r_minus) - r0) * half_size;
    } else {
        float stretch = (1.0 + r0 * r0) / (1.0 - q * q);
        texels = width * stretch * half_size;
        shift = r0 * sigma * sigma * stretch * half_size;
    }
}

// Integer width w0 and blend fraction (result (1 - frac) F(w0) + frac F(w0 + 1)) of an order-n
// kernel of T texels; w0 + 1 never exceeds max_width.
void satbake_blend_width(int order, float texels, int max_width, out int w0, out float frac) {
    float q = texels * texels + float(order - 1) / float(order);
    int w = int(floor(sqrt(q)));
    if (float((w + 1) * (w + 1)) <= q) w += 1;
    if (w > 1 && float(w * w) > q) w -= 1;
    w = max(w, 1);
    float f = clamp((q - float(w * w)) / float(2 * w + 1), 0.0, 1.0);
    if (w >= max_width) {
        w = max_width - 1;
        f = 1.0;
    }
    w0 = w;
    frac = f;
}
