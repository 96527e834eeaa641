/* Pass 1: the nearest accepted hit p-hat (RENDERING.md "Pass 1").
 * Z correction: the hit's true depth goes to gl_FragDepth (linear over the
 * frame's depth range, so the LESS test keeps the smallest t), and the
 * one-channel target keeps t-hat, the distance from the ray's start (p-hat
 * = o + t-hat d); t-hat > 0 marks a hit. With frame.scene.w on, nodes
 * entirely behind the scene's depth at the pixel are rejected first. */

void main()
{
  LocalRay ray;
  if (!local_ray(ray)) {
    discard;
  }
  float r = v_radius;
  float kd = dot(frame.depth_row.xyz, ray.d); /* depth per unit of t */
  if (frame.scene.w > 0.0) {
    /* Scene-depth rejection: where the ray enters the support behind the
     * scene's surface, every hit of this node is hidden (the composite
     * would drop it), so nothing is computed. */
    float zw = texelFetch(scene_depth_tex, ivec2(gl_FragCoord.xy), 0).r;
    if (zw < 1.0) {
      float ndc_z = 2.0 * zw - 1.0;
      float scene = frame.scene.z > 0.5 ? frame.scene.y / (ndc_z + frame.scene.x) :
                                          (frame.scene.y - ndc_z) / frame.scene.x;
      float entry = frame.clip.z + r * (ray.s0 - ray.h) * kd;
      if (entry > scene * (1.0 + SLIM_SCENE_DEPTH_SLACK)) {
        discard;
      }
    }
  }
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
