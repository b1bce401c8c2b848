// Back wall: shares PRT material 0 with the floor, so floor and wall shadow each other and
// exchange bounced light.
/*PRT
PrtReceiver0 SHOrder(4) Rays(512) Bounces(2) Spectral(1) DiffuseCoef(cPlaster)
*/

float3 cPlaster <string UIWidget = "Color";> = {0.75, 0.7, 0.62};

float4 main(float4 prt : COLOR0) : COLOR { return prt; }
