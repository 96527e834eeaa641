/* Viewport composite: the shaded SLIM colour into the bound framebuffer,
 * with the depth of the SLIM hit under the caller's projection, so scene
 * objects and the surface occlude each other (depth test LESS_EQUAL). The
 * quad covers frame.rect, whose pixels the colour and geometry textures
 * hold from texel (0, 0) on. */

void main()
{
  ivec2 px = ivec2(v_uv * frame.viewport.xy) - ivec2(frame.rect.xy);
  vec4 color = texelFetch(color_tex, px, 0);
  if (!(color.a > 0.0)) {
    discard;
  }
  vec4 pos = vec4(texelFetch(geom_tex, px, 0).xyz, 1.0);
  float clip_z = dot(frame.mvp_row2, pos);
  float clip_w = dot(frame.mvp_row3, pos);
  gl_FragDepth = clamp(0.5 * clip_z / clip_w + 0.5, 0.0, 1.0);
  out_color = color;
}
