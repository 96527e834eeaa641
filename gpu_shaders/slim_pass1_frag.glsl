/* Pass 1: the nearest accepted hit p-hat (RENDERING.md "Pass 1").
 * Z correction: the hit's true depth goes to gl_FragDepth (linear in the
 * frame's depth range, so the LESS test keeps the smallest t), and the
 * target keeps (p-hat - eye, t-hat); t-hat > 0 marks a hit. */

void main()
{
  LocalRay ray;
  if (!local_ray(ray)) {
    discard;
  }
  float r = v_sphere.w;
  float kd = dot(frame.depth_row.xyz, ray.d);
  if (kd <= 0.0) {
    discard;
  }
  vec2 window = depth_window(ray, r, kd);
  vec4 p = ray_polynomial(ray.m, ray.d);
  vec3 roots;
  int n = ray_roots(p, ray.h, roots);
  float s = 0.0;
  bool found = false;
  for (int i = 0; i < 3; i++) {
    if (i < n && !found && root_accepted(p, roots[i], window.x, window.y)) {
      s = roots[i];
      found = true;
    }
  }
  if (!found) {
    discard;
  }
  float t = r * (ray.s0 + s);
  gl_FragDepth = clamp((t * kd - frame.clip.z) * frame.clip.w, 0.0, 1.0);
  out_hat = vec4(v_sphere.xyz + r * (ray.m + s * ray.d), t);
}
