// Columns: exported with no blocker (the talk's "column exported with no blocker": the floor
// does not shadow them, PRT material 1), and blockers of the floor's simulation (material 0),
// where their stone colour tints the light they bounce onto the floor. One column is baked with
// this shader and drawn three times more as instances (`instance_of`, rotated about the
// vertical); the bluish one has its own bake (column_tinted.fx). Spectral(1): the bluish stone
// (a scene-file override of cStone) would be lost by mono transfer.
/*PRT
PrtReceiver1 SHOrder(4) Rays(512) Spectral(1) DiffuseCoef(cStone)
PrtBlocker0 DiffuseCoef(cStone)
*/

float3 cStone <string UIWidget = "Color";> = {0.82, 0.8, 0.76};

float4 main(float4 prt : COLOR0) : COLOR { return prt; }
