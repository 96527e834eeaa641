/* Pass 2: blend the neighbourhood of p-hat (RENDERING.md "Pass 2").
 * Each node takes its accepted root closest to t-hat and contributes when
 * |t_j - t_hat| <= kappa r, with w = (1 - rho^2)^2 applied once:
 * out_sum_n += (w n_j, w), out_sum_t += w t_j (ADDITIVE_PREMULT), t_j the
 * distance from the pixel's ray start o (gpu/frame.py: at depth clip.z,
 * near the model): every p_j of a pixel lies on its ray, so
 * sum w (p_j - o) = (sum w t_j) d and one float replaces three.
 * Fragments are rejected against t-hat before the polynomial is touched. */

void main()
{
  float t_hat = texelFetch(t_hat_tex, ivec2(gl_FragCoord.xy), 0).r;
  if (!(t_hat > 0.0)) {
    discard; /* no hit in pass 1 */
  }
  LocalRay ray;
  if (!local_ray(ray)) {
    discard;
  }
  float r = v_radius;
  float kappa = frame.counts.z;
  float s_hat = t_hat / r - ray.s0;
  if (s_hat - kappa > ray.h || s_hat + kappa < -ray.h) {
    discard; /* this node's support along the ray is out of p-hat's reach */
  }
  float kd = dot(frame.depth_row.xyz, ray.d);
  vec4 p = ray_polynomial(ray.m, ray.d);
  vec3 roots;
  bvec3 ok;
  intersect_local(p, ray, r, kd, roots, ok);
  vec3 gap = mix(vec3(1e30), abs(roots - s_hat), vec3(ok));
  float s = roots.x;
  float best = gap.x;
  if (gap.y < best) {
    s = roots.y;
    best = gap.y;
  }
  if (gap.z < best) {
    s = roots.z;
    best = gap.z;
  }
  if (!(best <= kappa)) {
    discard;
  }
  vec3 u = ray.m + s * ray.d;
  float rho2 = ray.q + s * s;
  vec3 g = node_gradient(u);
  float g_len2 = dot(g, g);
  if (!(rho2 < 1.0) || !(g_len2 > 0.0)) {
    discard;
  }
  float w = (1.0 - rho2) * (1.0 - rho2);
  vec3 n_j = g * inversesqrt(g_len2);
#if !SLIM_ORIENTED
  if (dot(n_j, ray.d) > 0.0) {
    n_j = -n_j; /* unoriented models: the normal faces the viewer */
  }
#endif
  out_sum_n = vec4(w * n_j, w);
  out_sum_t = w * r * (ray.s0 + s);
}
