/* Viewport composite: the shaded SLIM colour into the bound framebuffer,
 * with the depth of the SLIM hit under the caller's projection, so scene
 * objects and the surface occlude each other (depth test LESS_EQUAL). The
 * quad covers frame.rect, whose pixels the colour and geometry textures
 * hold from texel (0, 0) on. The depth written is that of the hit moved
 * towards the eye along the pixel's ray, by depth_bias model units along
 * the normal (0 in offscreen use): in the 3D view Blender has already
 * drawn the object's own render mesh, which lies within its error of the
 * surface, and the exact surface must win over it. With mesh_edges on,
 * the silhouette's outermost pixels are left to that mesh, which Blender
 * antialiases. Colours stay scene-linear: Blender's view transform applies
 * to what the 3D view's draw handlers write, as to its own drawing. */

bool hit_at(ivec2 px)
{
  ivec2 size = textureSize(color_tex, 0);
  if (any(lessThan(px, ivec2(0))) || any(greaterThanEqual(px, size))) {
    return false;
  }
  return texelFetch(color_tex, px, 0).a > 0.0;
}

void main()
{
  ivec2 px = ivec2(v_uv * frame.viewport.xy) - ivec2(frame.rect.xy);
  vec4 color = texelFetch(color_tex, px, 0);
  if (!(color.a > 0.0)) {
    discard;
  }
  if (mesh_edges > 0.5 && !(hit_at(px + ivec2(1, 0)) && hit_at(px - ivec2(1, 0)) && hit_at(px + ivec2(0, 1)) &&
                            hit_at(px - ivec2(0, 1)))) {
    /* The silhouette's pixel ring shows the render mesh as Blender drew it,
     * antialiased by the viewport's own setting. */
    discard;
  }
  vec3 hit = texelFetch(geom_tex, px, 0).xyz;
  if (depth_bias > 0.0) {
    vec2 ndc = (vec2(px) + frame.rect.xy + 0.5) * (2.0 / frame.viewport.xy) - 1.0;
    vec3 dir = normalize(frame.ray_dir0.xyz + ndc.x * frame.ray_dirx.xyz + ndc.y * frame.ray_diry.xyz);
    vec3 normal = texelFetch(normal_tex, px, 0).xyz;
    hit -= depth_bias / max(abs(dot(normal, dir)), SLIM_BIAS_MIN_COS) * dir;
  }
  vec4 pos = vec4(hit, 1.0);
  float clip_z = dot(frame.mvp_row2, pos);
  float clip_w = dot(frame.mvp_row3, pos);
  gl_FragDepth = clamp(0.5 * clip_z / clip_w + 0.5, 0.0, 1.0);
  out_color = color;
}
