// The shadow of an instanced column on the floor: instances (`instance_of` in the scene file)
// take part in no simulation, so each instanced column has this blocker-only stand-in in the
// floor's outdoor simulation (PRT material 0), where its stone colour tints the light it
// bounces onto the floor.
/*PRT
PrtBlocker0 DiffuseCoef(cStone)
*/

float3 cStone <string UIWidget = "Color";> = {0.82, 0.8, 0.76};

float4 main(float4 prt : COLOR0) : COLOR { return 0; }
