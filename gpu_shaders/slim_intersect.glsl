/* Per node and ray: the local intersection of docs/RENDERING.md (steps 1-5),
 * line by line as slim_addon/core/render/intersect.py, in the node's radius-scaled
 * frame re-centred on the ray's point closest to the node centre.
 *
 * The node's polynomial arrives in flat varyings (slim_node_vert.glsl):
 *   v_lin   = (k0, k_x, k_y, k_z)
 *   v_quad0 = (k_xx, k_yy, k_zz, k_xy / 2), v_quad1 = (k_yz / 2, k_zx / 2, k_xxx, k_yyy)
 *   v_cubic0 = (k_zzz, k_xxy, k_xxz, k_yyx), v_cubic1 = (k_yyz, k_zzx, k_zzy, k_xyz)
 * Defines: SLIM_MAX_DEGREE, SLIM_CULL, SLIM_CUBIC_ITERATIONS (core/render/options.py's
 * CUBIC_ITERATIONS, the reference's budget too). */

struct LocalRay {
  vec3 d;   /* unit direction (model = local directions) */
  vec3 m;   /* the ray's point closest to the centre, local units */
  float s0; /* ray parameter of m from the origin, local units */
  float q;  /* |m|^2 */
  float h;  /* half chord: s in [-h, h] */
  vec2 window; /* the depths a root may have: [near, far] within the clipping region */
};

/* The depth window of this fragment's ray: [near, far] narrowed to the
 * clipping region (frame.clip_region.x planes, kept where n.x + w >= 0),
 * which a ray meets in one interval, as clip_region.ray_interval does on
 * the CPU. The ray is the pixel's (gpu/frame.py: affine in NDC, starting
 * at depth clip.z); an empty window comes back with x > y. */
vec2 depth_window()
{
  vec2 window = frame.clip.xy;
  int count = int(frame.clip_region.x);
  if (count == 0) {
    return window;
  }
  vec2 ndc = gl_FragCoord.xy * (2.0 / frame.viewport.xy) - 1.0;
  vec3 org = frame.ray_org0.xyz + ndc.x * frame.ray_orgx.xyz + ndc.y * frame.ray_orgy.xyz;
  vec3 dir = frame.ray_dir0.xyz + ndc.x * frame.ray_dirx.xyz + ndc.y * frame.ray_diry.xyz;
  float kd = dot(frame.depth_row.xyz, dir); /* depth per unit of u along org + u dir */
  for (int i = 0; i < SLIM_CLIP_PLANES; i++) {
    if (i >= count) {
      break;
    }
    vec4 plane = clip_plane(i);
    float a = dot(plane.xyz, org) + plane.w;
    float b = dot(plane.xyz, dir);
    float cross_depth = frame.clip.z - (a / b) * kd; /* where a + u b = 0 */
    if (b > 0.0) {
      window.x = max(window.x, cross_depth);
    }
    else if (b < 0.0) {
      window.y = min(window.y, cross_depth);
    }
    else if (a < 0.0) {
      window = vec2(1.0, 0.0);
    }
  }
  return window;
}

/* Steps 1-2; false when the ray misses the support (q >= 1). */
bool local_ray(out LocalRay ray)
{
  ray.window = depth_window();
  ray.d = normalize(v_dir);
  ray.s0 = -dot(v_org, ray.d);
  ray.m = v_org + ray.s0 * ray.d;
  ray.q = dot(ray.m, ray.m);
  ray.h = sqrt(max(1.0 - ray.q, 0.0));
  return ray.q < 1.0;
}

#if SLIM_MAX_DEGREE >= 2
/* A u for the symmetric matrix of the quadratic part. */
vec3 quad_times(vec3 u)
{
  return vec3(v_quad0.x * u.x + v_quad0.w * u.y + v_quad1.y * u.z,
              v_quad0.y * u.y + v_quad0.w * u.x + v_quad1.x * u.z,
              v_quad0.z * u.z + v_quad1.x * u.y + v_quad1.y * u.x);
}
#endif

#if SLIM_MAX_DEGREE >= 3
/* Gradient of the cubic part (homogeneous of degree 3). */
vec3 cubic_gradient(vec3 u)
{
  float x = u.x, y = u.y, z = u.z;
  float cxxx = v_quad1.z, cyyy = v_quad1.w, czzz = v_cubic0.x, cxxy = v_cubic0.y;
  float cxxz = v_cubic0.z, cyyx = v_cubic0.w, cyyz = v_cubic1.x, czzx = v_cubic1.y;
  float czzy = v_cubic1.z, cxyz = v_cubic1.w;
  return vec3(3.0 * cxxx * x * x + 2.0 * cxxy * x * y + 2.0 * cxxz * x * z + cyyx * y * y +
                  czzx * z * z + cxyz * y * z,
              3.0 * cyyy * y * y + cxxy * x * x + 2.0 * cyyx * x * y + 2.0 * cyyz * y * z +
                  czzy * z * z + cxyz * x * z,
              3.0 * czzz * z * z + cxxz * x * x + cyyz * y * y + 2.0 * czzx * x * z +
                  2.0 * czzy * y * z + cxyz * x * y);
}
#endif

/* grad_u g(u), local units. */
vec3 node_gradient(vec3 u)
{
  vec3 g = v_lin.yzw;
#if SLIM_MAX_DEGREE >= 2
  g += 2.0 * quad_times(u);
#endif
#if SLIM_MAX_DEGREE >= 3
  g += cubic_gradient(u);
#endif
  return g;
}

/* Step 3: g(m + s d) = p.x + p.y s + p.z s^2 + p.w s^3 (exact Taylor at m).
 * For a homogeneous part H of degree k with trilinear form T:
 * quadratic Q(m + s d) = Q(m) + 2 s d.Am + s^2 Q(d);
 * cubic C(m + s d) = C(m) + s grad C(m).d + s^2 grad C(d).m + s^3 C(d). */
vec4 ray_polynomial(vec3 m, vec3 d)
{
  vec4 p = vec4(v_lin.x + dot(v_lin.yzw, m), dot(v_lin.yzw, d), 0.0, 0.0);
#if SLIM_MAX_DEGREE >= 2
  vec3 am = quad_times(m);
  p.x += dot(am, m);
  p.y += 2.0 * dot(am, d);
  p.z = dot(quad_times(d), d);
#endif
#if SLIM_MAX_DEGREE >= 3
  vec3 gm = cubic_gradient(m);
  vec3 gd = cubic_gradient(d);
  p.x += dot(gm, m) * (1.0 / 3.0);
  p.y += dot(gm, d);
  p.z += dot(gd, m);
  p.w = dot(gd, d) * (1.0 / 3.0);
#endif
  return p;
}

float poly_value(vec4 p, float s)
{
  return ((p.w * s + p.z) * s + p.y) * s + p.x;
}

float poly_slope(vec4 p, float s)
{
  return (3.0 * p.w * s + 2.0 * p.z) * s + p.y;
}

/* Real roots of a s^2 + b s + c (a != 0) by the stable form; returns how
 * many (0, 1 or 2), unordered. */
int stable_quadratic(float a, float b, float c, out float r1, out float r2)
{
  r1 = 0.0;
  r2 = 0.0;
  float disc = b * b - 4.0 * a * c;
  if (disc < 0.0) {
    return 0;
  }
  float sq = sqrt(disc);
  float qq = -0.5 * (b + (b >= 0.0 ? sq : -sq));
  r1 = qq / a;
  if (qq == 0.0) {
    return 1;
  }
  r2 = c / qq;
  return 2;
}

#if SLIM_MAX_DEGREE >= 3
/* The root of the monotone p in (lo, hi) where it changes sign: safeguarded
 * Newton/bisection (intersect.bracketed_newton), until nothing moves. */
float bracketed_newton(vec4 p, float lo, float hi, bool lo_negative)
{
  float x = 0.5 * (lo + hi);
  float step_prev = hi - lo;
  for (int i = 0; i < SLIM_CUBIC_ITERATIONS; i++) {
    float f = poly_value(p, x);
    float df = poly_slope(p, x);
    bool zero = f == 0.0;
    bool same_as_lo = (f < 0.0) == lo_negative;
    if (zero || same_as_lo) {
      lo = x;
    }
    if (zero || !same_as_lo) {
      hi = x;
    }
    float xn = x - f / df;
    bool newton_ok = xn >= lo && xn <= hi && abs(xn - x) <= 0.5 * step_prev;
    float x_new = zero ? x : (newton_ok ? xn : 0.5 * (lo + hi));
    step_prev = abs(x_new - x);
    if (x_new == x) {
      break;
    }
    x = x_new;
  }
  return x;
}

/* Cubic roots in [-h, h], ascending: split at the critical points into the
 * monotone pieces [-h, b1], (b1, b2], (b2, h] and refine each bracketed
 * root (intersect._cubic_roots). */
int cubic_roots(vec4 p, float h, out vec3 roots)
{
  roots = vec3(0.0);
  float c1, c2;
  int nc = stable_quadratic(3.0 * p.w, 2.0 * p.z, p.y, c1, c2);
  if (nc == 1) {
    c2 = c1;
  }
  float b1 = h, b2 = h;
  if (nc > 0) {
    b1 = clamp(min(c1, c2), -h, h);
    b2 = clamp(max(c1, c2), -h, h);
  }
  vec3 a = vec3(-h, b1, b2);
  vec3 b = vec3(b1, b2, h);
  int n = 0;
  for (int i = 0; i < 3; i++) {
    if (a[i] > b[i]) {
      continue;
    }
    float fa = poly_value(p, a[i]);
    float fb = poly_value(p, b[i]);
    bool change = (fa <= 0.0 && fb >= 0.0) || (fa >= 0.0 && fb <= 0.0);
    if (i > 0 && fa == 0.0) {
      change = false; /* left-open pieces: a shared breakpoint counts once */
    }
    if (!change) {
      continue;
    }
#if SLIM_CULL
    /* Back-face culling keeps only roots where p' <= 0: inside a rising
     * piece p' > 0, so its root needs no refinement. */
    if (fb > fa && fa != 0.0 && fb != 0.0) {
      continue;
    }
#endif
    float s;
    if (fa == 0.0) {
      s = a[i];
    }
    else if (fb == 0.0) {
      s = b[i];
    }
    else {
      s = bracketed_newton(p, a[i], b[i], fa < 0.0);
    }
    roots[n] = s;
    n++;
  }
  return n;
}
#endif

/* Step 5 on one root: inside the support, depth in the ray's window (depth =
 * clip.z + t kd, t = r (s0 + s) from the ray's start at depth clip.z) and,
 * with back-face culling, entering the solid (p'(s) <= 0, evaluated as the
 * reference does). */
bool root_accepted(vec4 p, LocalRay ray, float s, float r, float kd)
{
  float depth = frame.clip.z + r * (ray.s0 + s) * kd;
  bool ok = abs(s) <= ray.h && depth >= ray.window.x && depth <= ray.window.y;
#if SLIM_CULL
  ok = ok && poly_slope(p, s) <= 0.0;
#endif
  return ok;
}

/* Steps 3-5 after the ray polynomial (intersect.intersect_local): the roots
 * in ascending order and which are accepted, ok.x for roots.x, ok.y for
 * roots.y, ok.z for roots.z. */
void intersect_local(vec4 p, LocalRay ray, float r, float kd, out vec3 roots, out bvec3 ok)
{
#if SLIM_MAX_DEGREE >= 3
  if (p.w != 0.0) {
    int n = cubic_roots(p, ray.h, roots);
    ok.x = n > 0 && root_accepted(p, ray, roots.x, r, kd);
    ok.y = n > 1 && root_accepted(p, ray, roots.y, r, kd);
    ok.z = n > 2 && root_accepted(p, ray, roots.z, r, kd);
    return;
  }
#endif
  /* Quadratic, branch-free: qq = -(p1 + sign(p1) sqrt(disc)) / 2, roots
   * qq / p2 and p0 / qq. With p2 == 0 the second is the linear root
   * -p0 / p1 and the first does not exist; with p1 == p2 == 0 neither. */
  float disc = p.y * p.y - 4.0 * p.z * p.x;
  float sq = sqrt(max(disc, 0.0));
  float qq = -0.5 * (p.y + (p.y >= 0.0 ? sq : -sq));
  bool has1 = disc >= 0.0 && p.z != 0.0;
  bool has2 = disc >= 0.0 && qq != 0.0;
  float r1 = has1 ? qq / p.z : 0.0;
  float r2 = has2 ? p.x / qq : 0.0;
  bool swap = has1 && has2 && r2 < r1;
  roots = vec3(swap ? r2 : r1, swap ? r1 : r2, 0.0);
  ok = bvec3(swap ? has2 : has1, swap ? has1 : has2, false);
  ok.x = ok.x && root_accepted(p, ray, roots.x, r, kd);
  ok.y = ok.y && root_accepted(p, ray, roots.y, r, kd);
}
