/* Pass 2: blend the neighbourhood of p-hat (RENDERING.md "Pass 2").
 * Each node takes its accepted root closest to t-hat and contributes when
 * |t_j - t_hat| <= kappa r, with w = (1 - rho^2)^2 applied once:
 * out_sum_p += (w (p_j - eye), w), out_sum_n += (w n_j, w) (ADDITIVE_PREMULT).
 * Fragments are rejected against t-hat before the polynomial is touched. */

void main()
{
  vec4 hat = texelFetch(hat_tex, ivec2(gl_FragCoord.xy), 0);
  if (!(hat.w > 0.0)) {
    discard; /* no hit in pass 1 */
  }
  LocalRay ray;
  if (!local_ray(ray)) {
    discard;
  }
  float r = v_sphere.w;
  float kappa = frame.counts.z;
  float s_hat = hat.w / r - ray.s0;
  if (s_hat - kappa > ray.h || s_hat + kappa < -ray.h) {
    discard; /* the support along this ray is out of reach of p-hat */
  }
  float kd = dot(frame.depth_row.xyz, ray.d);
  vec2 window = depth_window(ray, r, kd);
  vec4 p = ray_polynomial(ray.m, ray.d);
  vec3 roots;
  int n = ray_roots(p, ray.h, roots);
  float s = 0.0;
  float best = 1e30;
  for (int i = 0; i < 3; i++) {
    if (i < n && root_accepted(p, roots[i], window.x, window.y)) {
      float gap = abs(roots[i] - s_hat);
      if (gap < best) {
        best = gap;
        s = roots[i];
      }
    }
  }
  if (!(best <= kappa)) {
    discard;
  }
  vec3 u = ray.m + s * ray.d;
  float rho2 = ray.q + s * s;
  vec3 g = node_gradient(u);
  float g_len = length(g);
  if (!(rho2 < 1.0) || !(g_len > 0.0)) {
    discard;
  }
  float w = (1.0 - rho2) * (1.0 - rho2);
  vec3 n_j = g / g_len;
#if !SLIM_ORIENTED
  if (dot(n_j, ray.d) > 0.0) {
    n_j = -n_j; /* unoriented models: the normal faces the viewer */
  }
#endif
  out_sum_p = vec4(w * (v_sphere.xyz + r * u), w);
  out_sum_n = vec4(w * n_j, w);
}
