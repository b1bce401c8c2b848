// Columns: exported with no blocker (the talk's "column exported with no blocker"), alone in
// their PRT materials, outdoor (10) and indoor (11), so that the column they bake is
// autonomous and its instances (`instance_of`, rotated about the vertical) are exact; outdoor
// blockers of the floor's simulation (material 0), where their stone colour tints the light
// they bounce onto the floor. The bluish column has its own bake (column_tinted.fx).
// Spectral(1): the bluish stone (a scene-file override of cStone) stays inside the transfer.
/*PRT
PrtReceiver10 SHOrder(4) Rays(512) Spectral(1) DiffuseCoef(cStone)
PrtReceiver11 SHOrder(4) Rays(512) Spectral(1) DiffuseCoef(cStone)
PrtBlocker0 DiffuseCoef(cStone)
*/

float3 cStone <string UIWidget = "Color";> = {0.82, 0.8, 0.76};

float4 main(float4 prt : COLOR0) : COLOR { return prt; }
