/* The clipping region (slim_addon/core/render/clip_region.py; Blender's
 * Alt+B): frame.clip_region.x planes in model space relative to the anchor,
 * a point kept where dot(n, x) + w >= 0. Shared by the node vertex stage
 * (culling whole supports) and the pass-1/2 fragments (slim_intersect.glsl,
 * the exact cut along each ray). */

vec4 clip_plane(int i)
{
  return i == 0 ? frame.clip_plane0 : i == 1 ? frame.clip_plane1 : i == 2 ? frame.clip_plane2 :
         i == 3 ? frame.clip_plane3 : i == 4 ? frame.clip_plane4 : frame.clip_plane5;
}

/* The sphere (c, r) lies entirely outside one plane
 * (clip_region.spheres_outside): none of its roots can be drawn. */
bool outside_clip_region(vec3 c, float r)
{
  int count = int(frame.clip_region.x); /* uniform: without a region the loop ends at once */
  for (int i = 0; i < SLIM_CLIP_PLANES; i++) {
    if (i >= count) {
      break;
    }
    vec4 plane = clip_plane(i);
    if (dot(plane.xyz, c) + plane.w < -r) {
      return true;
    }
  }
  return false;
}
