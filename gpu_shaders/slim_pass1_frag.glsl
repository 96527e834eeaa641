/* Pass 1: the nearest accepted hit p-hat (RENDERING.md "Pass 1").
 * Z correction: the hit's true depth goes to gl_FragDepth (linear over the
 * frame's depth range, so the LESS test keeps the smallest t), and the
 * one-channel target keeps t-hat, the distance from the ray's start (p-hat
 * = o + t-hat d); t-hat > 0 marks a hit. */

void main()
{
  LocalRay ray;
  if (!local_ray(ray)) {
    discard;
  }
  float r = v_radius;
  float kd = dot(frame.depth_row.xyz, ray.d); /* depth per unit of t */
  vec4 p = ray_polynomial(ray.m, ray.d);
  vec3 roots;
  bvec3 ok;
  intersect_local(p, ray, r, kd, roots, ok);
  if (!any(ok)) {
    discard;
  }
  float s = ok.x ? roots.x : (ok.y ? roots.y : roots.z);
  float t = r * (ray.s0 + s);
  gl_FragDepth = clamp(t * kd * frame.clip.w, 0.0, 1.0); /* (depth - clip.z) * clip.w */
  out_t_hat = t;
}
